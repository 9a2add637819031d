"""One drive's share of a labels run: its content hash, the identity of its part, and the job that makes or reuses it.

A drive's part lives in ``<out>.parts/`` (`bevmod_core.parts.PartsFolder`) under
the name ``<drive>.<identity>.mcap``. The identity hashes everything that
decides the part's bytes: the labels format, the label configuration, the
drive's content hash (calibration, OXTS, tracklets, timestamps, images, and
the Velodyne scans when depth is on), the override entries that apply to the
drive with their numbers, and the code (library versions and a hash of the
labeller's source). So a part is reused only by a run that would write exactly it; anything else labels the drive again. The
part's bytes are checked against the checksum recorded when it was written
before it is reused (a damaged part is discarded, said in the log, and redone).
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bevmod_core.errors import BevmodError, InputError
from bevmod_core.kitti import KittiDrive
from bevmod_core.parts import PartsFolder
from bevmod_core.provenance import sha256_file, sha256_json, versions
from bevmod_label.config import LabelConfig
from bevmod_label.drive_labels import DriveResult, label_drive
from bevmod_label.mcap_out import read_part_result
from bevmod_label.overrides import Override

FORMAT = "bevmod.labels/1"
PART_LIBRARIES = ("bevmod-core", "bevmod-label", "mcap", "numpy", "opencv-python-headless")  # they shape a part's bytes
CALIBRATION_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")
SKIPPED_SUFFIX = ".skipped"  # a drive refused while labelling under --skip-invalid: the reason, as a part of its own
PART_BYTES_PER_FRAME = 130_000  # beyond its images: labels, masks, depth (124 kB measured at 1242x375)


def content_sha256(drive: KittiDrive, depth: bool) -> str:
    """Hash of what the labels are made from: calibration, OXTS, tracklets, timestamps, images (and scans if ``depth``)."""
    files = [drive.date_dir / name for name in CALIBRATION_FILES]
    files += [drive.tracklet_path, drive.path / "oxts" / "timestamps.txt"]
    files += sorted((drive.path / "oxts" / "data").glob("*.txt"))
    files += [p for s in ("image_02", "velodyne_points") if (p := drive.path / s / "timestamps.txt").is_file()]
    files += [drive.image_path(frame, 2) for frame in drive.image_frames(2)]
    if depth:
        files += [drive.velodyne_path(frame) for frame in drive.velodyne_frames()]
    lines = "".join(f"{path.relative_to(drive.root).as_posix()}:{_sha256(path)}\n" for path in sorted(files))
    return hashlib.sha256(lines.encode()).hexdigest()


def _sha256(path: Path) -> str:
    try:
        return sha256_file(path)
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", path) from None


def part_name(drive: str, config: LabelConfig, content: str, overrides: list[tuple[int, Override]]) -> str:
    identity = sha256_json(
        {
            "format": FORMAT,
            "label_config": config.to_dict(),
            "content_sha256": content,
            "overrides": [[number, o.to_dict()] for number, o in overrides],
            "code": code_identity(),
        }
    )
    return f"{drive}.{identity[:24]}.mcap"


@functools.cache
def code_identity() -> dict[str, Any]:
    """The versions and the source of the code that writes a part: an edit to the labeller (or to the KITTI
    readers, the depth projection or the MCAP layout it uses) makes new parts, an unrelated commit does not."""
    import bevmod_core
    import bevmod_label

    core = Path(bevmod_core.__file__).parent
    sources = [*Path(bevmod_label.__file__).parent.glob("*.py"), *(core / "kitti").glob("*.py")]
    sources += [core / name for name in ("depth.py", "foxglove.py", "geometry.py", "grid.py", "labels.py")]
    digest = hashlib.sha256()
    for path in sorted(sources):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return {
        "versions": {k: v for k, v in versions().items() if k in PART_LIBRARIES},
        "source_sha256": digest.hexdigest(),
    }


@dataclass(frozen=True)
class DriveJob:
    """What a worker needs to label one drive; picklable."""

    drive_path: Path
    overrides: list[tuple[int, Override]]
    frames: int  # for the progress bar


@dataclass(frozen=True)
class JobSettings:
    config: LabelConfig
    output: Path
    skip_invalid: bool
    merge_only: bool  # reuse parts only: a drive without one is reported missing, not labelled


@dataclass(frozen=True)
class Outcome:
    drive: str
    result: DriveResult | None  # None when skipped or missing
    reused: bool = False
    skipped: str | None = None  # the line saying why, under --skip-invalid
    missing: bool = False  # merge_only and no finished part
    part: str | None = None  # the name of its part in the parts folder, where it has one


class _InvalidDriveError(Exception):
    """Carries a drive's own problem out of the part's write block, apart from a full disk (which is the output's)."""

    def __init__(self, error: BevmodError):
        super().__init__(error.one_line())
        self.error = error


def run_job(
    job: DriveJob, settings: JobSettings, advance: Callable[[int], None], log: Callable[[str], None]
) -> Outcome:
    """Reuse the drive's finished part if it is there and intact, else label the drive into a new part."""
    drive = KittiDrive.from_path(job.drive_path)
    config = settings.config
    parts = PartsFolder(settings.output, "label", log=log)  # the parent holds the folder's lock
    content = content_sha256(drive, config.depth)
    name = part_name(drive.name, config, content, job.overrides)
    reused = _reuse(parts, name, drive.name, settings.skip_invalid)
    if reused is not None:
        advance(job.frames)
        return reused
    if settings.merge_only:
        return Outcome(drive.name, None, missing=True)
    needed = sum(p.stat().st_size for p in (drive.path / "image_02" / "data").glob("*.png"))
    needed += PART_BYTES_PER_FRAME * job.frames
    try:
        with parts.write(name, needed) as tmp:
            try:
                result = label_drive(drive, config, job.overrides, tmp, content, advance)
            except BevmodError as exc:
                raise _InvalidDriveError(exc) from None
    except _InvalidDriveError as invalid:
        if not settings.skip_invalid:
            error = invalid.error  # made anew with the hint: the one line is what crosses the process boundary
            raise type(error)(
                error.message, error.path, error.hint or "--skip-invalid labels the other drives"
            ) from None
        line = f"{drive.name}: {invalid.error.one_line()}"
        with parts.write(name + SKIPPED_SUFFIX) as tmp:
            tmp.write_text(line)
        return Outcome(drive.name, None, skipped=line)
    return Outcome(drive.name, result, part=name)


def _reuse(parts: PartsFolder, name: str, drive: str, skip_invalid: bool) -> Outcome | None:
    part = parts.verified(name)
    if part is not None:
        data: dict[str, Any] | None = read_part_result(part)
        if data is not None:
            return Outcome(drive, DriveResult.from_dict(data), reused=True, part=name)
        parts.discard(name, "it holds no drive result (written by another version?)")
    if skip_invalid:
        record = parts.verified(name + SKIPPED_SUFFIX)
        if record is not None:
            return Outcome(drive, None, reused=True, skipped=record.read_text())
    return None
