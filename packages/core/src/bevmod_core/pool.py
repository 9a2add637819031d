"""Jobs run side by side in worker processes, with their progress, and one clear line when a worker dies.

Synthesis writes its drives with it, the chain trains its runs with it.
spawn, not fork: the parent may hold threads (progress bars, OpenCV) that fork
would copy mid-state. An executor, not a ``multiprocessing.Pool``: a worker
that the OS kills breaks the executor at once, where a Pool would replace it
and wait for its job for ever. Workers ignore Ctrl-C (the parent ends them)
and leave when the parent dies (kill -9). They send their progress through a
queue and the parent draws it, so the bars are the same as in one process.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queues
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cv2

from bevmod_core.errors import BevmodError
from bevmod_core.progress import Progress
from bevmod_core.workers import become_worker, describe_exit

T = TypeVar("T")
Job = Callable[[int, Progress], T]  # job(item, progress); picklable: a module-level function or a partial of one


@dataclass(frozen=True)
class Jobs:
    """What the jobs are, for the line that says a worker died: ``where(item)`` is the folder an item writes."""

    where: Callable[[int], Path]
    doing: str = "writing"  # "a worker process died while writing this drive"
    noun: str = "drive"
    # A killed worker is most often the out-of-memory killer's doing: what to do about it, what survives.
    hint: str = "the machine may be out of memory: run again with fewer --workers; the finished drives are kept"


def run_jobs(job: Job[T], items: list[int], workers: int, progress: Progress, jobs: Jobs) -> list[T]:
    """``job(item, progress)`` for every item, in ``workers`` processes (in this one for 1); results in item order.

    A worker that dies (killed by the OS, out of memory) is a `BevmodError` naming ``jobs.where(item)`` of its
    item; a job's own error is raised as it is. Either way the other workers are stopped first.
    """
    if workers <= 1 or len(items) <= 1:
        return [job(item, progress) for item in items]
    context = multiprocessing.get_context("spawn")
    messages = context.Queue()
    executor = ProcessPoolExecutor(min(workers, len(items)), context, initializer=_start_worker, initargs=(messages,))
    # pid -> Process, private to the executor: read only to tell which worker died, and to stop them early
    processes: dict[int, Any] = getattr(executor, "_processes", {})  # filled as the workers start
    running: dict[int, int] = {}  # pid -> the item that worker is on, from its own messages
    futures = {executor.submit(_run, job, item): item for item in items}
    results: dict[int, T] = {}
    try:
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
            _drain(messages, progress, running)
            for future in done:
                results[futures[future]] = future.result()
    except BrokenProcessPool:
        executor.shutdown(wait=True)  # the broken executor has ended and joined every worker: exit codes are known
        _drain(messages, progress, running)
        raise _died(processes, running, jobs) from None
    except BaseException:  # a job failed, or Ctrl-C: do not wait for the other jobs
        for process in list(processes.values()):
            process.terminate()
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
        _drain(messages, progress, running)  # the last frames' progress, flushed by the workers as they left
        messages.close()
    return [results[item] for item in items]


def _died(processes: dict[int, Any], running: dict[int, int], jobs: Jobs) -> BevmodError:
    """The error for a broken pool: the worker that died on its own, not those the executor ended (SIGTERM)."""
    dead = {pid: p.exitcode for pid, p in processes.items() if p.exitcode not in (None, 0, -signal.SIGTERM)}
    named = [(jobs.where(running[pid]), code) for pid, code in dead.items() if pid in running]
    if named:
        path, code = named[0]
        return BevmodError(
            f"a worker process died ({describe_exit(code)}) while {jobs.doing} this {jobs.noun}", path, hint=jobs.hint
        )
    in_flight = ", ".join(jobs.where(item).name for item in sorted(running.values())) or "none had started"
    return BevmodError(f"a worker process died while {jobs.doing} {jobs.noun}s ({in_flight})", hint=jobs.hint)


def _drain(messages: Any, progress: Progress, running: dict[int, int]) -> None:
    """Pass on what the workers said: which item each is on, and their progress."""
    while True:
        try:
            kind, *args = messages.get_nowait()
        except queues.Empty:
            return
        if kind == "begin":
            running[args[0]] = args[1]
        elif kind == "end":
            running.pop(args[0], None)
        elif kind == "start":
            progress.start(*args)
        elif kind == "advance":
            progress.advance(*args)
        elif kind == "status":
            if (status := getattr(progress, "status", None)) is not None:  # a Progress that shows a status
                status(*args)
        else:
            progress.log(*args)


class _QueueProgress:
    """A worker's `Progress`: every call goes to the parent, which draws it."""

    def __init__(self, messages: Any):
        self._messages = messages

    def start(self, key: str, description: str, total: int | None) -> None:
        self._messages.put(("start", key, description, total))

    def advance(self, key: str, steps: int = 1) -> None:
        self._messages.put(("advance", key, steps))

    def status(self, key: str, text: str) -> None:
        self._messages.put(("status", key, text))

    def log(self, message: str) -> None:
        self._messages.put(("log", message))


_messages: Any = None


def _start_worker(messages: Any) -> None:
    global _messages
    become_worker()
    cv2.setNumThreads(1)  # parallel across processes, not within one
    _messages = messages


def _run(job: Job[T], item: int) -> T:
    assert _messages is not None, "the pool initializer did not run"
    pid = os.getpid()
    _messages.put(("begin", pid, item))
    result = job(item, _QueueProgress(_messages))
    _messages.put(("end", pid, item))
    return result
