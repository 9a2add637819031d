"""`bevmod demo` and `bevmod reproduce` say up front when their training will run in fp32 on the CPU."""

from __future__ import annotations

import bevmod_model.runtime
from bevmod_cli.commands.chain import fp32_note


def test_a_cpu_without_native_bf16_is_told_that_training_takes_longer(monkeypatch):
    monkeypatch.setattr(bevmod_model.runtime, "cpu_has_bf16", lambda: False)
    note = fp32_note("cpu")
    assert note is not None and "train in fp32" in note and "twice the minutes" in note
    monkeypatch.setattr(bevmod_model.runtime, "cpu_has_bf16", lambda: True)
    assert fp32_note("cpu") is None
