"""`bevmod eval`'s default `--runtime auto`: the report names the runtime that ran and why, and scores torch fp32
beside it on the same frames."""

from __future__ import annotations

import dataclasses
import importlib.util

import pytest
import torch
from eval_inputs import QUICK

from bevmod_eval import EvalConfig, evaluate, read_report
from bevmod_model import load_checkpoint
from bevmod_model.runtimes import AUTO, choose_runtime, installed_runtimes

pytestmark = pytest.mark.slow  # an evaluation, and an export where auto leaves torch


def test_auto_is_the_default_of_eval():
    assert EvalConfig().runtime == "auto" and EvalConfig().precision == "auto"


def test_the_report_names_the_runtime_auto_ran_and_scores_torch_fp32_beside_it(
    synthetic, trained_run, tmp_path, monkeypatch
):
    monkeypatch.setenv("BEVMOD_CACHE", str(tmp_path / "cache"))
    config = dataclasses.replace(QUICK, runtime="auto", precision="auto", compare_precisions=None)
    report = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "report", config)
    ((name, result),) = report.checkpoints.items()
    rule = choose_runtime("auto", "auto", torch.device("cpu"), load_checkpoint(trained_run).config)
    expected = result.speed
    if rule.runtime == AUTO:  # fp32 on a CPU: the fastest of the runtimes installed, timed at eval's batch
        assert expected.runtime in installed_runtimes() and expected.precision == "fp32"
        assert expected.runtime_why.startswith("auto: the fastest fp32 runtime at batch ")
    else:
        assert (expected.runtime, expected.precision, expected.runtime_why) == (rule.runtime, rule.precision, rule.why)
    scored, *beside = result.precisions
    assert (scored.runtime, scored.precision) == (expected.runtime, expected.precision)
    markdown = (tmp_path / "report" / "report.md").read_text()
    assert f"ran in {expected.runtime} {expected.precision}: {expected.runtime_why}." in markdown
    assert read_report(tmp_path / "report" / "report.json").checkpoints[name].speed == result.speed
    if expected.runtime != "torch":
        torch_fp32 = next(p for p in beside if (p.runtime, p.precision, p.flip_average) == ("torch", "fp32", False))
        assert f"| {expected.precision} | {expected.runtime} |" in markdown and "| fp32 | torch |" in markdown
        # The same decisions as torch fp32, float rounding aside: within 0.1 point of IoU on these frames.
        assert torch_fp32.max_probability_difference < 1e-3
        assert abs(torch_fp32.moving_iou - scored.moving_iou) <= 1e-3
        assert abs(torch_fp32.static_iou - scored.static_iou) <= 1e-3


@pytest.mark.skipif(importlib.util.find_spec("openvino") is None, reason="openvino not installed")
def test_on_a_cpu_without_bf16_auto_times_the_fp32_runtimes(monkeypatch):
    from bevmod_model import runtime

    monkeypatch.setattr(runtime, "cpu_has_bf16", lambda: False)
    choice = choose_runtime("auto", EvalConfig().precision, torch.device("cpu"))
    assert (choice.runtime, choice.precision) == (AUTO, "fp32") and "openvino" in choice.why
