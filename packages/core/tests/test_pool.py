"""`bevmod_core.pool`: results in item order or as they finish, a job's user error in the parent as the worker
raised it (one line, its path and hint), a bug with its traceback, a dead worker as one `WorkerDiedError`."""

from __future__ import annotations

import sys
from functools import partial
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # spawned workers import the jobs by name (spawn passes sys.path)

from pool_jobs import bug_on_two, die_on_one, refuse_three, remember, square, started

from bevmod_core.errors import BevmodError, ConfigError, WorkerDiedError
from bevmod_core.pool import Jobs, Worker, imap_jobs, run_jobs
from bevmod_core.progress import NullProgress

JOBS = Jobs(where=lambda item: Path(f"/out/item-{item}"), doing="squaring", noun="item", hint="run it again")


@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_item_order_and_as_they_finish(workers):
    assert run_jobs(square, [3, 1, 2], workers, NullProgress(), JOBS) == [9, 1, 4]
    assert sorted(imap_jobs(square, [3, 1, 2], workers, NullProgress(), JOBS)) == [(0, 9), (1, 1), (2, 4)]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_user_error_in_a_worker_is_the_same_error_in_the_parent(workers):
    with pytest.raises(ConfigError) as caught:
        run_jobs(refuse_three, [1, 2, 3, 4], workers, NullProgress(), JOBS)
    assert caught.value.path == "/in/item-3" and caught.value.hint == "leave it out"
    assert caught.value.one_line() == "/in/item-3: three is not allowed (leave it out)"


def test_a_bug_in_a_worker_keeps_its_traceback():
    with pytest.raises(ZeroDivisionError) as caught:
        run_jobs(bug_on_two, [1, 2, 3], 2, NullProgress(), JOBS)
    assert "in bug_on_two" in str(caught.value.__cause__)  # the worker's traceback, as the executor sends it


def test_a_worker_killed_by_the_os_is_one_line_naming_its_item():
    with pytest.raises(WorkerDiedError) as caught:
        run_jobs(die_on_one, [0, 1, 2, 3], 2, NullProgress(), JOBS)
    line = caught.value.one_line()
    assert isinstance(caught.value, BevmodError) and "\n" not in line
    assert line == (
        "/out/item-1: a worker process died (killed by SIGKILL: the out-of-memory killer, or kill -9) while squaring"
        " this item (run it again)"
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_each_worker_starts_once_before_its_jobs(workers):
    seen = run_jobs(started, [0, 1, 2], workers, NullProgress(), JOBS, Worker(start=partial(remember, "started")))
    assert all(markers == ["started"] for markers in seen)
