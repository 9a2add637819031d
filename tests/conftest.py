"""Fixtures of the end-to-end tests (every package installed)."""

from __future__ import annotations

import sys

import pytest

from bevmod_cli.main import main


@pytest.fixture
def bevmod_here(monkeypatch, capsys):
    """`bevmod ARGS` run in this process (through `main`, which maps user errors to one line and exit 1), for the
    tests that need no process of its own: each `bevmod` process pays the import of every stage.
    Returns (exit status, stdout, stderr)."""

    def run(*args: str) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["bevmod", *args])
        with pytest.raises(SystemExit) as exit_:
            main()
        captured = capsys.readouterr()
        return exit_.value.code or 0, captured.out, captured.err

    return run
