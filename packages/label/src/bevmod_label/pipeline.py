"""`label_kitti`: KITTI raw drives to one labels MCAP, drives in parallel, resumable, optionally in shards.

Each drive is labelled into a part of its own in ``<out>.parts/`` (see
`bevmod_label.drive_parts`); a run reuses the intact parts already there and
labels the other drives, then merges every part, in drive order, into the
output (written inside the parts folder and renamed onto ``<out>``, so a kill
at any moment leaves no output and nothing outside the parts folder), and
removes the folder. A run with a `Shard` labels only that shard's drives and
leaves their parts for a final run without a shard, which merges them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bevmod_core.atomic import output_errors, writable_folder
from bevmod_core.errors import ConfigError, InputError
from bevmod_core.kitti import KittiDrive, find_drives
from bevmod_core.parts import LOCK_NAME, PartsFolder
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, sha256_file
from bevmod_core.shards import Shard
from bevmod_core.workers import check_workers
from bevmod_label.config import LabelConfig
from bevmod_label.drive_labels import DriveResult
from bevmod_label.drive_parts import FORMAT, DriveJob, JobSettings, Outcome
from bevmod_label.mcap_out import merge_parts
from bevmod_label.overrides import Override, check_against, read_overrides
from bevmod_label.shards import shard_drives
from bevmod_label.stats import ClassCounts, statistics_record
from bevmod_label.validate import check_drive
from bevmod_label.workers import run_jobs

__all__ = ["FORMAT", "LabelSummary", "label_kitti"]


@dataclass(frozen=True)
class LabelSummary:
    output: Path
    artifact_id: str | None  # None for a shard: its parts are not an artifact until merged
    drives: list[DriveResult]
    skipped: list[str]  # one line per drive left out with --skip-invalid
    statistics: dict[str, Any]
    overrides_unused: list[int]  # 1-based numbers of override entries for drives that were not labelled
    seconds: float
    reused: list[str] = field(default_factory=list)  # drives whose finished part was reused
    shard: Shard | None = None
    parts_folder: Path | None = None  # where a shard left its parts

    @property
    def frames(self) -> int:
        return sum(d.frames for d in self.drives)

    @property
    def without_depth(self) -> list[str]:
        """Drives labelled without LiDAR depth (no Velodyne scans, or depth off)."""
        return [d.drive for d in self.drives if not d.depth_frames]


def label_kitti(
    root: Path,
    output: Path,
    config: LabelConfig | None = None,
    pattern: str | Sequence[str] = "*",
    overrides_path: Path | None = None,
    workers: int | None = 1,
    skip_invalid: bool = False,
    progress: Progress | None = None,
    shard: Shard | None = None,
    merge_only: bool = False,
) -> LabelSummary:
    """Label every drive under ``root`` matching ``pattern`` (a glob, or several) into the MCAP ``output``.

    Nothing appears under ``output`` until it is complete. A drive that fails
    `check_drive`, or whose frames turn out damaged while it is labelled, stops
    the run with its one-line error, unless ``skip_invalid``, which labels the
    others and reports it in ``skipped``. ``workers`` processes label drives in
    parallel (None: one per CPU). With ``shard``, only that shard's drives are
    labelled, into ``<output>.parts/``; a later run without a shard merges
    them. ``merge_only`` refuses to label: every drive must have its part.
    """
    started = time.perf_counter()
    config = config or LabelConfig()
    progress = progress or NullProgress()
    workers = check_workers(workers)
    if shard is not None and merge_only:
        raise ConfigError("--merge combines the shards' parts; it cannot be one shard", hint="drop --shard or --merge")
    output = _check_output(Path(output))
    overrides = read_overrides(overrides_path) if overrides_path else []
    found = find_drives(root, pattern)
    mine = shard_drives(shard, found) if shard else found
    if shard:
        progress.log(f"shard {shard}: {len(mine)} of {len(found)} drives")
    settings = JobSettings(config, output, skip_invalid, merge_only)

    with PartsFolder(output, "label", progress.log, shard.lock_name if shard else LOCK_NAME) as parts:
        try:
            outcomes, skipped = _label_drives(parts, mine, overrides, overrides_path, settings, workers, progress)
        except BaseException:
            if not shard and not parts.names():  # nothing finished to keep for a rerun
                parts.remove()
            raise
        results = [o.result for o in outcomes if o.result is not None]
        elsewhere = {d.name for d in found} - {d.name for d in mine}  # other shards' drives: their entries apply there
        used = {r.drive for r in results} | elsewhere
        summary: dict[str, Any] = dict(
            output=output,
            drives=results,
            skipped=skipped,
            overrides_unused=[i for i, o in enumerate(overrides, start=1) if o.drive not in used],
            reused=[o.drive for o in outcomes if o.reused],
            shard=shard,
        )
        if shard:
            counts = sum((r.counts for r in results), ClassCounts())
            return LabelSummary(
                artifact_id=None,
                statistics=_statistics(config, results, counts),
                seconds=time.perf_counter() - started,
                parts_folder=parts.folder,
                **summary,
            )
        if not results:
            raise InputError(f"no drive left to label ({len(skipped)} skipped as invalid)", root)
        dataset = _dataset_record(config, results, overrides, overrides_path, skipped)
        _merge(parts, [o for o in outcomes if o.result is not None], dataset, progress)
        parts.remove()
    return LabelSummary(
        artifact_id=dataset["provenance"]["artifact_id"],
        statistics=dataset["statistics"],
        seconds=time.perf_counter() - started,
        **summary,
    )


def _label_drives(
    parts: PartsFolder,
    drives: list[KittiDrive],
    overrides: list[Override],
    overrides_path: Path | None,
    settings: JobSettings,
    workers: int,
    progress: Progress,
) -> tuple[list[Outcome], list[str]]:
    """Check the drives, then label (or reuse) each into its part: the outcomes, and the skipped drives' lines."""
    drives, skipped = _checked(drives, settings.config, settings.skip_invalid, progress)
    for drive in drives:
        check_against(overrides, drive.name, drive.tracklets, overrides_path)
    numbered = list(enumerate(overrides, start=1))
    jobs = [DriveJob(d.path, [(i, o) for i, o in numbered if o.drive == d.name], d.num_frames) for d in drives]
    for drive in drives:
        progress.start(drive.name, drive.name, drive.num_frames)
    outcomes = run_jobs(jobs, settings, workers, progress)
    _refuse_missing(outcomes, parts)
    reused = sum(o.reused for o in outcomes)
    if reused:
        progress.log(f"reused the finished parts of {reused} of {len(jobs)} drives from {parts.folder}")
    return outcomes, sorted(skipped + [o.skipped for o in outcomes if o.skipped])


def _check_output(output: Path) -> Path:
    """Refuse an output that cannot be: a folder, or a place that is not a writable folder (before any work)."""
    if output.is_dir():
        raise InputError("output path is a folder", output, hint="give a file name such as labels.mcap")
    writable_folder(output.parent)
    return output


def _checked(
    drives: list[KittiDrive], config: LabelConfig, skip_invalid: bool, progress: Progress
) -> tuple[list[KittiDrive], list[str]]:
    """The drives that pass `check_drive`; with ``skip_invalid`` the others as lines, else the first problem raised."""
    good, skipped = [], []
    for drive in drives:
        problem = check_drive(drive, depth=config.depth)
        if problem is None:
            good.append(drive)
            continue
        if not skip_invalid:
            problem.hint = problem.hint or "--skip-invalid labels the other drives"
            raise problem
        skipped.append(f"{drive.name}: {problem.one_line()}")
        progress.log(f"skipped {skipped[-1]}")
    return good, skipped


def _refuse_missing(outcomes: list[Outcome], parts: PartsFolder) -> None:
    missing = [o.drive for o in outcomes if o.missing]
    if missing:
        listed = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise InputError(
            f"--merge: {len(missing)} drives have no finished part for these options ({listed})",
            parts.folder,
            hint="run the shards that label them, with the same options, or drop --merge to label them here",
        )


def _merge(parts: PartsFolder, outcomes: list[Outcome], dataset: dict[str, Any], progress: Progress) -> None:
    """Copy the parts into the output: written inside the parts folder, renamed onto the output when complete."""
    paths = [parts.path(o.part) for o in outcomes if o.part is not None]
    needed = sum(p.stat().st_size for p in paths)
    progress.start("merge", f"writing {parts.output.name}", len(paths))
    tmp = parts.path(f".merged.{os.getpid()}.partial")
    try:
        with output_errors(parts.output, needed):
            with open(tmp, "wb") as stream:
                merge_parts(paths, stream, dataset, on_part=lambda _: progress.advance("merge"))
            os.replace(tmp, parts.output)
    finally:
        tmp.unlink(missing_ok=True)


def _statistics(config: LabelConfig, results: list[DriveResult], counts: ClassCounts) -> dict[str, Any]:
    return statistics_record(
        counts, config.classes, sum(r.frames for r in results), sum(r.frames_with_image for r in results)
    )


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
                "depth_frames": r.depth_frames,
                "has_depth": r.depth_frames > 0,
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
        "statistics": _statistics(config, results, counts),
    }
