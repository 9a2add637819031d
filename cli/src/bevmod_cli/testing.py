"""For tests that run `bevmod` as a user does: a child process, its exit status and its two streams."""

from __future__ import annotations

import os
import subprocess
import sys


def command(*args: str) -> list[str]:
    """The command line of `bevmod ARGS` in this interpreter (for tests that start it with `subprocess.Popen`)."""
    return [sys.executable, "-m", "bevmod_cli", *args]


def environment() -> dict[str, str]:
    """This process's environment with one intra-op thread: the tests' tensors are small and the cores shared."""
    return {**os.environ, "OMP_NUM_THREADS": "1"}


def bevmod(*args: str, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    """Run `bevmod ARGS` to its end; its stdout and stderr as text."""
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=timeout, env=environment())


def bevmod_ok(*args: str) -> subprocess.CompletedProcess[str]:
    """Run `bevmod ARGS`, which must succeed (its stderr is the failure's message)."""
    result = bevmod(*args)
    assert result.returncode == 0, result.stderr
    return result
