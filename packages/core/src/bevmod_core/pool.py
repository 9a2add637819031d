"""Jobs run side by side in worker processes, with their progress, and one clear line when a worker dies.

The one pool of every stage: synthesis writes its drives with it, labelling
its drives, the flow stage its segments, the chain its training runs.
spawn, not fork: the parent may hold threads (progress bars, OpenCV) that fork
would copy mid-state. An executor, not a ``multiprocessing.Pool``: a worker
that the OS kills breaks the executor at once, where a Pool would replace it
and wait for its job for ever. Workers ignore Ctrl-C (the parent ends them)
and leave when the parent dies (kill -9). They send their progress through a
queue and the parent draws it, so the bars are the same as in one process.

A job's own error reaches the parent as it was raised (a `BevmodError` pickles
whole, so it is the same one line); a worker that dies is a `WorkerDiedError`
naming what it was doing, how it died and what to do.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cv2

from bevmod_core.errors import WorkerDiedError
from bevmod_core.progress import Progress
from bevmod_core.workers import become_worker, describe_exit

T = TypeVar("T")
I = TypeVar("I")  # an item of work: picklable
Job = Callable[[Any, Progress], T]  # job(item, progress); picklable: a module-level function or a partial of one
POLL_S = 0.1  # how often the parent draws the workers' progress and looks for a dead worker


@dataclass(frozen=True)
class Jobs:
    """What the jobs are, for the line that says a worker died: ``where(item)`` names the item (the folder it
    writes, or its work in words), first in the line."""

    where: Callable[[Any], Path | str]
    doing: str = "writing"  # "a worker process died (...) while writing this drive"
    noun: str = "drive"
    # A killed worker is most often the out-of-memory killer's doing: what to do about it, what survives.
    hint: str = "the machine may be out of memory: run again with fewer --workers; the finished drives are kept"


@dataclass(frozen=True)
class Worker:
    """What each worker process does besides its jobs (both picklable; None: nothing).

    ``start`` runs once in each worker before its first job (to open what every job reads). ``on_exit`` runs
    when the worker is ended before its jobs are done: by the parent stopping the pool (SIGTERM) or by the
    parent's death; it removes what the worker's unfinished job left (temporary files).
    """

    start: Callable[[], None] | None = None
    on_exit: Callable[[], None] | None = None


def run_jobs(
    job: Job[T], items: Sequence[I], workers: int, progress: Progress, jobs: Jobs, worker: Worker | None = None
) -> list[T]:
    """``job(item, progress)`` for every item, in ``workers`` processes (in this one for 1); results in item order.

    A worker that dies (killed by the OS, out of memory) is a `WorkerDiedError` naming ``jobs.where(item)`` of
    its item; a job's own error is raised as it is. Either way the other workers are stopped first.
    """
    results = dict(imap_jobs(job, items, workers, progress, jobs, worker))
    return [results[number] for number in range(len(items))]


def imap_jobs(
    job: Job[T], items: Sequence[I], workers: int, progress: Progress, jobs: Jobs, worker: Worker | None = None
) -> Iterator[tuple[int, T]]:
    """``(number, job(items[number], progress))`` as each job finishes: `run_jobs` for a caller that uses each
    result as soon as it is there. Closing the iterator early stops the workers."""
    worker = worker or Worker()
    if workers <= 1 or len(items) <= 1:
        if worker.start is not None:
            worker.start()
        for number, item in enumerate(items):
            yield number, job(item, progress)
        return
    context = multiprocessing.get_context("spawn")
    # a SimpleQueue writes through at once: a message is not lost when its sender dies right after
    messages = context.SimpleQueue()
    executor = ProcessPoolExecutor(
        min(workers, len(items)), context, initializer=_start_worker, initargs=(messages, worker)
    )
    processes: dict[int, Any] = {}  # pid -> multiprocessing.Process, to tell how a dead worker died
    running: dict[int, int] = {}  # pid -> the number of the item that worker is on, from its own messages
    futures: dict[Future[T], int] = {
        executor.submit(_run, job, number, item): number for number, item in enumerate(items)
    }
    pending = set(futures)
    try:
        while pending:
            done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            processes.update(_worker_processes(executor))
            _drain(messages, progress, running)
            for future in done:
                yield futures[future], future.result()  # a job's error (or a bug) is raised here
    except BrokenProcessPool:
        executor.shutdown(wait=True)  # the broken executor has ended and joined every worker: exit codes are known
        _drain(messages, progress, running)
        raise _died(processes, running, items, jobs) from None
    except BaseException:  # a job failed, Ctrl-C, or the caller stopped early: do not wait for the other jobs
        for process in processes.values():
            if process.is_alive():
                process.terminate()
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
        _drain(messages, progress, running)  # the last frames' progress, sent by the workers as they left
        messages.close()


def _worker_processes(executor: ProcessPoolExecutor) -> dict[int, Any]:
    """The executor's worker processes by pid. The executor keeps them in a private attribute, the only place
    that knows a worker's pid and exit code; read here alone, to say how a worker died and to stop them early."""
    return dict(getattr(executor, "_processes", None) or {})


def _died(processes: dict[int, Any], running: dict[int, int], items: Sequence[Any], jobs: Jobs) -> WorkerDiedError:
    """The error for a broken pool: the worker that died on its own, not those the executor ended (SIGTERM)."""
    dead = {pid: p.exitcode for pid, p in processes.items() if p.exitcode not in (None, 0, -signal.SIGTERM)}
    named = [(jobs.where(items[running[pid]]), code) for pid, code in dead.items() if pid in running]
    if named:
        where, code = named[0]
        return WorkerDiedError(
            f"a worker process died ({describe_exit(code)}) while {jobs.doing} this {jobs.noun}", where, jobs.hint
        )
    how = f" ({describe_exit(next(iter(dead.values())))})" if dead else ""
    in_flight = ", ".join(str(jobs.where(items[n])) for n in sorted(running.values())) or "none had started"
    return WorkerDiedError(f"a worker process died{how} while {jobs.doing} {jobs.noun}s ({in_flight})", hint=jobs.hint)


def _drain(messages: Any, progress: Progress, running: dict[int, int]) -> None:
    """Pass on what the workers said: which item each is on, and their progress."""
    while not messages.empty():
        kind, *args = messages.get()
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
_on_exit: Callable[[], None] | None = None


def _start_worker(messages: Any, worker: Worker) -> None:
    global _messages, _on_exit
    _messages, _on_exit = messages, worker.on_exit
    become_worker(before_exit=worker.on_exit)
    if worker.on_exit is not None:
        signal.signal(signal.SIGTERM, _ended)  # the parent ending the pool early
    cv2.setNumThreads(1)  # parallel across processes, not within one
    if worker.start is not None:
        worker.start()


def _ended(signum: int, frame: Any) -> None:
    """Clean up, then die of the signal as if unhandled (so the exit code says SIGTERM).

    Not a SystemExit: the executor's loop would catch it and keep the worker alive."""
    if _on_exit is not None:
        _on_exit()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _run(job: Job[T], number: int, item: Any) -> T:
    assert _messages is not None, "the pool initializer did not run"
    pid = os.getpid()
    _messages.put(("begin", pid, number))
    try:
        return job(item, _QueueProgress(_messages))
    finally:
        _messages.put(("end", pid, number))
