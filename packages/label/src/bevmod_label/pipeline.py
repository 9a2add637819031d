"""`label_kitti`: KITTI raw drives to one labels MCAP, drives in parallel, atomically."""

from __future__ import annotations

import multiprocessing
import queue
import signal
import tempfile
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import InputError
from bevmod_core.kitti import KittiDrive, find_drives
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, sha256_file
from bevmod_label.config import LabelConfig
from bevmod_label.drive_labels import DriveResult, label_drive
from bevmod_label.mcap_out import merge_parts
from bevmod_label.overrides import Override, check_against, read_overrides
from bevmod_label.stats import ClassCounts, statistics_record
from bevmod_label.validate import check_drive

FORMAT = "bevmod.labels/1"


@dataclass(frozen=True)
class LabelSummary:
    output: Path
    artifact_id: str
    drives: list[DriveResult]
    skipped: list[str]  # one line per drive left out with --skip-invalid
    statistics: dict[str, Any]
    overrides_unused: list[int]  # 1-based numbers of override entries for drives that were not labelled
    seconds: float

    @property
    def frames(self) -> int:
        return sum(d.frames for d in self.drives)


def label_kitti(
    root: Path,
    output: Path,
    config: LabelConfig | None = None,
    pattern: str = "*",
    overrides_path: Path | None = None,
    workers: int = 1,
    skip_invalid: bool = False,
    progress: Progress | None = None,
) -> LabelSummary:
    """Label every drive under ``root`` matching ``pattern`` into the MCAP ``output``.

    Nothing appears under ``output`` until it is complete. A drive that fails
    `check_drive` stops the run with its one-line error, unless
    ``skip_invalid``, which labels the others and reports it in ``skipped``.
    """
    config = config or LabelConfig()
    progress = progress or NullProgress()
    started = time.perf_counter()
    overrides = read_overrides(overrides_path) if overrides_path else []

    drives, skipped = [], []
    for drive in find_drives(root, pattern):
        problem = check_drive(drive)
        if problem is None:
            drives.append(drive)
            continue
        if not skip_invalid:
            problem.hint = problem.hint or "--skip-invalid labels the other drives"
            raise problem
        skipped.append(f"{drive.name}: {problem.one_line()}")
        progress.log(f"skipped {skipped[-1]}")
    if not drives:
        raise InputError(f"no drive left to label ({len(skipped)} skipped as invalid)", root)
    for drive in drives:
        check_against(overrides, drive.name, drive.tracklets, overrides_path)
    labelled_names = {d.name for d in drives}
    numbered = list(enumerate(overrides, start=1))

    for drive in drives:
        progress.start(drive.name, drive.name, drive.num_frames)
    with (
        atomic_path(Path(output)) as tmp,
        tempfile.TemporaryDirectory(prefix=f".{Path(output).name}.parts-", dir=tmp.parent) as parts_dir,
    ):
        jobs = [
            (d, [(i, o) for i, o in numbered if o.drive == d.name], Path(parts_dir) / f"{d.name}.mcap") for d in drives
        ]
        results = _run_jobs(jobs, config, workers, progress)
        dataset = _dataset_record(config, results, overrides, overrides_path, skipped)
        progress.start("merge", f"writing {Path(output).name}", len(results))
        with open(tmp, "wb") as stream:
            merge_parts([part for _, _, part in jobs], stream, dataset, on_part=lambda _: progress.advance("merge"))

    return LabelSummary(
        output=Path(output),
        artifact_id=dataset["provenance"]["artifact_id"],
        drives=results,
        skipped=skipped,
        statistics=dataset["statistics"],
        overrides_unused=[i for i, o in numbered if o.drive not in labelled_names],
        seconds=time.perf_counter() - started,
    )


def _run_jobs(
    jobs: list[tuple[KittiDrive, list[tuple[int, Override]], Path]],
    config: LabelConfig,
    workers: int,
    progress: Progress,
) -> list[DriveResult]:
    """Label the drives, in this process when ``workers`` is 1, else in a pool; results in job order."""
    if workers <= 1 or len(jobs) == 1:
        return [label_drive(d, config, o, part, partial(progress.advance, d.name)) for d, o, part in jobs]
    context = multiprocessing.get_context("spawn")
    updates = context.Queue()
    with context.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(updates,)) as pool:
        # Leaving this block for any reason (an error, Ctrl-C) terminates the workers.
        pending = [pool.apply_async(_label_job, (d.root, d.path, config, o, part)) for d, o, part in jobs]
        while not all(p.ready() for p in pending):
            _drain(updates, progress, timeout=0.1)
        _drain(updates, progress, timeout=0)
        return [p.get() for p in pending]


_updates: Any = None  # the worker's queue of (drive name, frames done) for the parent's progress bars


def _init_worker(updates: Any) -> None:
    global _updates
    _updates = updates
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it terminates the pool


def _label_job(root: Path, drive_path: Path, config: LabelConfig, overrides: list, part: Path) -> DriveResult:
    drive = KittiDrive.from_path(drive_path)
    return label_drive(drive, config, overrides, part, lambda n: _updates.put((drive.name, n)))


def _drain(updates: Any, progress: Progress, timeout: float) -> None:
    try:
        name, steps = updates.get(timeout=timeout) if timeout else updates.get_nowait()
        progress.advance(name, steps)
        while True:
            name, steps = updates.get_nowait()
            progress.advance(name, steps)
    except queue.Empty:
        return


def _dataset_record(
    config: LabelConfig,
    results: list[DriveResult],
    overrides: list[Override],
    overrides_path: Path | None,
    skipped: list[str],
) -> dict[str, Any]:
    overrides_sha = sha256_file(overrides_path) if overrides_path else None
    inputs = {"drives": {r.drive: r.content_sha256 for r in results}, "overrides_sha256": overrides_sha}
    counts = sum((r.counts for r in results), ClassCounts())
    applied: dict[int, int] = {}
    for r in results:
        for number, n in r.overrides_applied.items():
            applied[number] = applied.get(number, 0) + n
    return {
        "format": FORMAT,
        "grid": config.grid.to_dict(),
        "label_config": config.to_dict(),
        "provenance": make_provenance("label", config.to_dict(), inputs),
        "drives": {
            r.drive: {
                "frames": r.frames,
                "frames_with_image": r.frames_with_image,
                "tracks": r.decisions,
                "camera": r.camera,
                "content_sha256": r.content_sha256,
            }
            for r in results
        },
        "overrides": {
            "file": str(overrides_path) if overrides_path else None,
            "sha256": overrides_sha,
            "entries": [
                dict(o.to_dict(), object_frames_set=applied.get(i, 0)) for i, o in enumerate(overrides, start=1)
            ],
        },
        "skipped": skipped,
        "statistics": statistics_record(
            counts, config.classes, sum(r.frames for r in results), sum(r.frames_with_image for r in results)
        ),
    }
