"""Where the labels MCAP and the flow cache meet: which frames are samples, and whether the two belong together.

A sample is a frame with an image, a predecessor with an image in the same
drive, and a cached flow field (from the predecessor to it). Training,
evaluation and the chain all choose frames with `usable_samples`, so every
variant (with flow, with the previous frame, or with RGB alone) is trained and
scored on the same frames.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bevmod_core.errors import StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import LabelsReader


@dataclass(frozen=True)
class Sample:
    drive: str
    frame: int


def check_pair(labels: LabelsReader, flow: FlowCacheReader) -> None:
    """Refuse a flow cache that was not computed from these labels."""
    if flow.labels_artifact_id != labels.artifact_id:
        raise StaleArtifactError(
            f"flow cache was computed from labels {flow.labels_artifact_id}, not from {labels.path} "
            f"(artifact {labels.artifact_id})",
            flow.path,
            hint=f"recompute it with `bevmod flow {labels.path} --out FILE`",
        )


def usable_samples(labels: LabelsReader, flow: FlowCacheReader) -> list[Sample]:
    """Frames with an image, a predecessor with an image, and cached flow; in the labels' order."""
    has_image = {(k.drive, k.frame): k.has_image for k in labels.frames}
    return [
        Sample(k.drive, k.frame)
        for k in labels.frames
        if k.has_image and has_image.get((k.drive, k.frame - 1), False) and flow.has(k.drive, k.frame)
    ]


class SampleReaders:
    """The labels and flow readers of a dataset, opened lazily in each process that reads (data-loader workers).

    Datasets hold one and call ``readers()``; pickling it (to a worker) carries the paths only.
    """

    def __init__(self, labels_path: Path, flow_path: Path):
        self.labels_path, self.flow_path = Path(labels_path), Path(flow_path)
        self._open: tuple[int, LabelsReader, FlowCacheReader] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_open": None}

    def __call__(self) -> tuple[LabelsReader, FlowCacheReader]:
        if self._open is None or self._open[0] != os.getpid():
            self._open = (os.getpid(), LabelsReader(self.labels_path), FlowCacheReader(self.flow_path))
        return self._open[1], self._open[2]
