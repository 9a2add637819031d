"""The reliability suite: every case of cases.py, each a test, on inputs made once by the `bevmod` command.

Slow (each case runs the command in subprocesses; about 10 minutes for all on 2 cores), so apart from the
default run: ``pytest tests/reliability -m reliability``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # cases.py, by name

from cases import CASES, BrokenPromiseError, CannotRunHereError, Work, setup

pytestmark = [pytest.mark.reliability, pytest.mark.slow]


@pytest.fixture(scope="session")
def work(tmp_path_factory: pytest.TempPathFactory) -> Work:
    """Two synthetic drives, labelled, their flow, a one-epoch run, the labels of one drive: made by the command."""
    work = Work(tmp_path_factory.mktemp("reliability"))
    setup(work)
    return work


@pytest.mark.parametrize("promise", CASES, ids=[f"{stage}: {text}" for stage, text, _ in CASES])
def test_the_promise_holds(work, promise):
    stage, text, check = promise
    try:
        check(work)
    except BrokenPromiseError as exc:
        pytest.fail(f"{stage}: {text}: {exc}", pytrace=False)
    except CannotRunHereError as exc:
        pytest.skip(f"cannot run here: {exc}")
