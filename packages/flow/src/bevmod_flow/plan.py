"""What the flow stage computes: the frame pairs, their segments, and the split of drives into shards."""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bevmod_core.errors import ConfigError

SEGMENT_FRAMES = 16  # frames per part file: what a kill can lose per worker, against a file per few frames


class FrameKey(Protocol):
    @property
    def drive(self) -> str: ...
    @property
    def frame(self) -> int: ...
    @property
    def has_image(self) -> bool: ...


class FrameSource(Protocol):
    """Where the frames come from: `bevmod_core.labels.LabelsReader` is one; tests make others."""

    @property
    def artifact_id(self) -> str: ...
    @property
    def frames(self) -> Sequence[FrameKey]: ...
    def image(self, drive: str, frame: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) of one frame."""

    def __enter__(self) -> FrameSource: ...
    def __exit__(self, *exc: Any) -> Any: ...


SourceOpener = Callable[[], FrameSource]  # picklable: each worker process opens its own source


@dataclass(frozen=True)
class Segment:
    """Consecutive frames of one drive; the first one's predecessor is ``frames[0] - 1``."""

    drive_index: int
    drive: str
    frames: tuple[int, ...]

    @property
    def part_name(self) -> str:
        return part_name(self.drive_index, self.frames[0], self.frames[-1])


def part_name(drive_index: int, first: int, last: int) -> str:
    return f"part-{drive_index:04d}-{first:010d}-{last:010d}.h5"


PART_NAME = re.compile(r"part-(\d{4})-(\d{10})-(\d{10})\.h5")


def flow_frames(keys: Sequence[FrameKey]) -> dict[str, list[int]]:
    """Per drive, the frames that get flow: those with an image whose predecessor in the drive has one too."""
    with_image = {(key.drive, key.frame) for key in keys if key.has_image}
    by_drive: dict[str, list[int]] = {}
    for drive, frame in sorted(with_image):
        if (drive, frame - 1) in with_image:
            by_drive.setdefault(drive, []).append(frame)
    return by_drive


def plan_segments(todo: dict[str, list[int]], drive_order: Sequence[str], size: int = SEGMENT_FRAMES) -> list[Segment]:
    """Split each drive's frames into runs of consecutive frames of at most ``size``."""
    segments = []
    for drive_index, drive in enumerate(drive_order):
        run: list[int] = []
        for frame in todo.get(drive, []):
            if run and (frame != run[-1] + 1 or len(run) == size):
                segments.append(Segment(drive_index, drive, tuple(run)))
                run = []
            run.append(frame)
        if run:
            segments.append(Segment(drive_index, drive, tuple(run)))
    return segments


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (both from 1, as ``--shard K/N`` writes them): a share of the drives."""

    index: int
    count: int

    @classmethod
    def parse(cls, text: str) -> Shard:
        match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
        if not match:
            raise ConfigError(f"shard {text!r} is not K/N", hint="e.g. --shard 2/4: the second of four shards")
        shard = cls(int(match[1]), int(match[2]))
        if not 1 <= shard.index <= shard.count:
            raise ConfigError(f"shard {text!r}: K must be between 1 and N", hint="shards are numbered 1 to N")
        return shard

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"

    @property
    def lock_name(self) -> str:
        return f"lock-{self.index}-of-{self.count}"

    def drives(self, frames_per_drive: Mapping[str, int]) -> list[str]:
        """This shard's drives, sorted: the split balances frames (so wall time) over the shards.

        Drives are taken largest first (ties by name) and each goes to the
        shard with the fewest frames so far (ties: the lowest K). Every shard
        of one labels MCAP computes the same split, with no coordination.
        """
        loads = [0] * self.count
        mine = []
        for drive in sorted(frames_per_drive, key=lambda d: (-frames_per_drive[d], d)):
            k = min(range(self.count), key=lambda i: (loads[i], i))
            loads[k] += frames_per_drive[drive]
            if k == self.index - 1:
                mine.append(drive)
        return sorted(mine)


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def check_workers(workers: int | None) -> int | None:
    """``workers`` as given, refused if not a positive number (None: one per usable core)."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers must be a positive number, got {workers!r}", hint="leave it out for one per core")
    return workers
