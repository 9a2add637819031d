"""Drives labelled across processes, in `bevmod_core.pool` (a spawn executor, never a `multiprocessing.Pool`).

A worker the OS kills breaks the pool: the parent sees it within its poll
interval and stops with one line naming the drive the dead worker was
labelling (and how it died); every part finished before stays in the parts
folder for the rerun. A worker ended early (the parent stopping the pool, or
the parent killed with -9) first removes the temporary part it was writing.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path

from bevmod_core.parts import PartsFolder
from bevmod_core.pool import Jobs, Worker
from bevmod_core.pool import run_jobs as run_in_pool
from bevmod_core.progress import Progress
from bevmod_label.drive_parts import DriveJob, JobSettings, Outcome, run_job


def run_jobs(jobs: list[DriveJob], settings: JobSettings, workers: int, progress: Progress) -> list[Outcome]:
    """Each job's outcome, in job order: in this process for one worker (or one job), else in worker processes."""
    labelling = Jobs(
        where=lambda job: job.drive_path,
        doing="labelling",
        noun="drive",
        hint=f"finished drives are kept in {settings.output.name}.parts/ and reused by a rerun; if the machine ran "
        "out of memory, rerun with fewer --workers",
    )
    worker = Worker(start=partial(_start, PartsFolder(settings.output, "label").folder), on_exit=_remove_my_partials)
    return run_in_pool(partial(_label, settings), jobs, workers, progress, labelling, worker)


def _label(settings: JobSettings, job: DriveJob, progress: Progress) -> Outcome:
    return run_job(job, settings, partial(progress.advance, job.drive_path.name), progress.log)


_parts_folder: Path | None = None  # where this worker writes its temporary part files


def _start(parts_folder: Path) -> None:
    global _parts_folder
    _parts_folder = parts_folder


def _remove_my_partials() -> None:
    if _parts_folder is not None:
        for tmp in _parts_folder.glob(f".*.{os.getpid()}.partial"):
            tmp.unlink(missing_ok=True)
