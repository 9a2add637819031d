"""What the stages' worker processes share: the usable CPUs, the workers option, a worker that ignores Ctrl-C and
leaves with its parent, and the words for how a worker died."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from bevmod_core.errors import ConfigError
from bevmod_core.workers import check_workers, describe_exit, usable_cpus


def test_usable_cpus_are_this_process_affinity():
    expected = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert usable_cpus() == expected >= 1


def test_the_workers_option():
    assert check_workers(None) == usable_cpus()
    assert check_workers(3) == 3
    for bad in (-1, 0, 1.5, True, "2"):
        with pytest.raises(ConfigError, match=r"workers must be a whole number >= 1, got"):
            check_workers(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("exitcode", "words"),
    [
        (None, "it vanished"),
        (-signal.SIGKILL, "killed by SIGKILL: the out-of-memory killer, or kill -9"),
        (-signal.SIGSEGV, "killed by SIGSEGV"),
        (3, "exit code 3"),
    ],
)
def test_how_a_worker_died(exitcode, words):
    assert describe_exit(exitcode) == words


def _worker_that_waits(marker: str) -> None:
    from bevmod_core.workers import become_worker

    def leave() -> None:
        with open(marker, "w") as stream:
            stream.write("left")

    become_worker(before_exit=leave)
    os.kill(os.getpid(), signal.SIGINT)  # ignored: Ctrl-C is the parent's
    with open(marker + ".tmp", "w") as stream:
        stream.write(str(os.getpid()))
    os.replace(marker + ".tmp", marker + ".ready")
    time.sleep(60)


def test_a_worker_ignores_ctrl_c_and_leaves_when_its_parent_is_killed(tmp_path):
    """A parent (spawned, as the stages' pools are) killed with SIGKILL: its worker runs ``before_exit`` and exits."""
    marker = tmp_path / "left"
    parent = textwrap.dedent(
        f"""
        import multiprocessing, sys, time
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_workers import _worker_that_waits

        if __name__ == "__main__":
            context = multiprocessing.get_context("spawn")
            context.Process(target=_worker_that_waits, args=({str(marker)!r},)).start()
            time.sleep(60)
        """
    )
    process = subprocess.Popen([sys.executable, "-c", parent])
    try:
        ready = marker.with_name("left.ready")
        deadline = time.monotonic() + 60
        while not ready.exists() and time.monotonic() < deadline:
            assert process.poll() is None, "the parent ended early"
            time.sleep(0.05)
        worker_pid = int(ready.read_text())
        assert not marker.exists()  # alive after its SIGINT
        process.kill()
        process.wait(timeout=10)
        deadline = time.monotonic() + 10
        while _alive(worker_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker_pid), "the worker outlived its killed parent"
        assert marker.read_text() == "left"
    finally:
        if process.poll() is None:
            process.kill()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as stream:
            return stream.read().split(") ")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
