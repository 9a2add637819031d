"""What the flow stage computes: the frame pairs and their segments (the split into shards: `bevmod_core.shards`)."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bevmod_core.shards import Shard as Shard  # `bevmod_flow.Shard` is imported from here
from bevmod_core.workers import usable_cpus

default_workers = usable_cpus  # the name benchmarks/bench_flow.py imports; the one copy is in core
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
