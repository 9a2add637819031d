"""Labels against a ground truth of who moved when: precision and recall of "moving" per object-frame.

The truth comes from `bevmod synth`'s ``ground_truth.json`` sidecar (format
``bevmod.synth.ground_truth/1``): per tracklet (same 0-based track ids as the
XML), ``first_frame`` and a ``moving`` flag per frame (true speed > 0).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from bevmod_core.errors import InputError
from bevmod_core.labels import LabelsReader
from bevmod_core.metrics import Confusion

Truth = dict[tuple[int, int], bool]  # (track id, frame) -> moving


@dataclass
class MotionAgreement:
    """The motion decisions against the truth, per object-frame: the counts and every disagreement."""

    counts: Confusion = field(default_factory=Confusion)
    errors: list[tuple[str, int, int, bool]] = field(default_factory=list)  # (drive, track, frame, labelled moving)

    @property
    def precision(self) -> float | None:
        return self.counts.precision

    @property
    def recall(self) -> float | None:
        return self.counts.recall

    @property
    def object_frames(self) -> int:
        return self.counts.total


def read_ground_truth(drive_dir: Path) -> Truth:
    path = Path(drive_dir) / "ground_truth.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("no ground-truth sidecar (drives from `bevmod synth` have one)", path) from None
    return {(o["track_id"], o["first_frame"] + k): bool(m) for o in data["objects"] for k, m in enumerate(o["moving"])}


def motion_agreement(labels: LabelsReader, truth: dict[str, Truth], labelled_only: bool = False) -> MotionAgreement:
    """Compare every object-frame of the drives in ``truth`` (or only the labelled ones) with the truth."""
    result = MotionAgreement()
    for key in labels.frames:
        if key.drive not in truth:
            continue
        for obj in labels.record(key.drive, key.frame)["objects"]:
            if labelled_only and not obj["labelled"]:
                continue
            predicted, actual = obj["moving"], truth[key.drive][(obj["track_id"], key.frame)]
            result.counts += Confusion(
                tp=int(predicted and actual),
                fp=int(predicted and not actual),
                fn=int(actual and not predicted),
                tn=int(not predicted and not actual),
            )
            if predicted != actual:
                result.errors.append((key.drive, obj["track_id"], key.frame, predicted))
    return result
