"""Drives labelled across processes, as the flow stage does it: a spawn `ProcessPoolExecutor`, never a `Pool`.

A `multiprocessing.Pool` replaces a worker the OS kills and never delivers
that job's result, so a parent waiting on it waits for ever. An executor
breaks instead: the parent sees it within its poll interval and stops with
one line naming the drive the dead worker was labelling (and how it died);
every part finished before stays in the parts folder for the rerun. Workers
ignore Ctrl-C (the parent's to handle) and exit by themselves when the parent
is killed (`bevmod_core.workers.become_worker`), so a kill -9 of the parent
leaves no orphan labelling on.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from functools import partial
from pathlib import Path
from typing import Any

from bevmod_core.errors import BevmodError
from bevmod_core.parts import PartsFolder
from bevmod_core.progress import Progress
from bevmod_core.workers import become_worker, describe_exit
from bevmod_label.drive_parts import DriveJob, JobSettings, Outcome, run_job

POLL_S = 0.2  # how often the parent looks at the workers' progress and at dead workers


def run_jobs(jobs: list[DriveJob], settings: JobSettings, workers: int, progress: Progress) -> list[Outcome]:
    """Each job's outcome, in job order: in this process for one worker (or one job), else in a process pool."""
    if workers <= 1 or len(jobs) <= 1:
        return [run_job(job, settings, partial(progress.advance, job.drive_path.name), progress.log) for job in jobs]
    return _Pool(min(workers, len(jobs)), progress).run(jobs, settings)


class _Pool:
    def __init__(self, workers: int, progress: Progress):
        self.workers = workers
        self.progress = progress
        self.context = multiprocessing.get_context("spawn")  # fork would copy the parent's threads mid-state
        # a SimpleQueue writes through at once: a message is not lost when its sender dies right after
        self.messages = self.context.SimpleQueue()
        self.labelling: dict[int, str] = {}  # worker pid -> drive it is labelling
        self.processes: dict[int, Any] = {}  # worker pid -> multiprocessing.Process, to read how a dead one died

    def run(self, jobs: list[DriveJob], settings: JobSettings) -> list[Outcome]:
        executor = ProcessPoolExecutor(self.workers, self.context, initializer=_start_worker, initargs=(self.messages,))
        futures: dict[Future[Outcome], int] = {executor.submit(_run, job, settings): i for i, job in enumerate(jobs)}
        outcomes: list[Outcome | None] = [None] * len(jobs)
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                self.processes.update(getattr(executor, "_processes", None) or {})
                self._drain()
                for future in done:
                    if isinstance(future.exception(), BrokenProcessPool):
                        # the executor ends the other workers: wait for it, so that their exit codes are known
                        executor.shutdown(wait=True)
                        raise self._dead_worker(settings) from None
                    outcomes[futures[future]] = future.result()  # a drive's error (or a bug) is raised here
            self._drain()
        finally:
            if pending:  # stopping early (an error, Ctrl-C): do not wait for the drives still being labelled
                for process in self.processes.values():
                    if process.is_alive():
                        process.terminate()
            executor.shutdown(wait=True, cancel_futures=True)
        return [o for o in outcomes if o is not None]

    def _drain(self) -> None:
        while not self.messages.empty():
            kind, *rest = self.messages.get()
            if kind == "start":
                pid, drive = rest
                self.labelling[pid] = drive
            elif kind == "done":
                self.labelling.pop(rest[0], None)
            elif kind == "advance":
                self.progress.advance(*rest)
            elif kind == "log":
                self.progress.log(rest[0])

    def _dead_worker(self, settings: JobSettings) -> BevmodError:
        """The one line for a worker that died: which drive it was labelling, how it died, what survives."""
        self._drain()
        dead = {}
        for pid, drive in self.labelling.items():
            process = self.processes.get(pid)
            code = process.exitcode if process is not None else None
            if code != -signal.SIGTERM:  # the executor ends the other workers with SIGTERM once one has died
                dead[drive] = code
        what = (
            ", ".join(f"{drive} ({describe_exit(code)})" for drive, code in sorted(dead.items())) or "(unknown drive)"
        )
        return BevmodError(
            f"a worker process died while labelling drive {what}",
            settings.output,
            hint=f"finished drives are kept in {settings.output.name}.parts/ and reused by a rerun; if the machine "
            "ran out of memory, rerun with fewer --workers",
        )


_messages: Any = None  # the worker's end of the parent's SimpleQueue
_parts_folder: Path | None = None  # where this worker writes its temporary part files


def _start_worker(messages: Any) -> None:
    global _messages
    _messages = messages
    become_worker(before_exit=_remove_my_partials)  # a parent killed with -9: leave no temporary part behind
    signal.signal(signal.SIGTERM, _ended)  # the parent ending the pool early


def _ended(signum: int, frame: Any) -> None:
    """Remove this worker's temporary part, then die of the signal as if unhandled (so its exit code says SIGTERM).

    Not a SystemExit: the executor's loop would catch it and keep the worker alive."""
    _remove_my_partials()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _remove_my_partials() -> None:
    if _parts_folder is not None:
        for tmp in _parts_folder.glob(f".*.{os.getpid()}.partial"):
            tmp.unlink(missing_ok=True)


def _run(job: DriveJob, settings: JobSettings) -> Outcome:
    global _parts_folder
    _parts_folder = PartsFolder(settings.output, "label").folder
    name, pid = job.drive_path.name, os.getpid()
    _messages.put(("start", pid, name))
    advance: Callable[[int], None] = lambda n: _messages.put(("advance", name, n))  # noqa: E731
    try:
        return run_job(job, settings, advance, lambda line: _messages.put(("log", line)))
    finally:
        _messages.put(("done", pid))
