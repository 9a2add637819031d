"""What is scored: which frames (held-out drives by default), which classes, and the ground truth on the model's grid."""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass

import numpy as np

from bevmod_core.errors import ConfigError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid, GridResampler
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.labels import LabelsReader, class_layer_value
from bevmod_core.samples import Sample, usable_samples
from bevmod_eval.checkpoints import Evaluated

CLASS_SETS = ("vehicles", "all")


def choose_samples(
    labels: LabelsReader, flow: FlowCacheReader, evaluated: list[Evaluated], drives: tuple[str, ...] | None
) -> tuple[list[Sample], str]:
    """The frames scored, and a sentence saying how they were chosen.

    With ``drives`` (names or globs), those drives (a note where a checkpoint
    trained on one of them); without, the checkpoints' validation drives when
    they trained on these labels (all the same ones, else refused), or every drive.
    """
    samples = usable_samples(labels, flow)
    names = sorted({s.drive for s in samples})
    if drives is not None:
        for pattern in drives:
            if not fnmatch.filter(names, pattern):
                raise ConfigError(f"--drives {pattern!r} matches no drive with samples ({', '.join(names)})")
        chosen = [name for name in names if any(fnmatch.fnmatchcase(name, p) for p in drives)]
        selection = f"drives matching {' or '.join(repr(p) for p in drives)}"
        for item in evaluated:
            if item.checkpoint.record.trained_on(labels.artifact_id):
                overlap = sorted(set(chosen) & set(item.checkpoint.record.train_drives))
                if overlap:
                    item.notes.append(f"evaluated on drives it was trained on: {', '.join(overlap)}")
    else:
        held_out = {
            item.checkpoint.record.val_drives
            for item in evaluated
            if item.checkpoint.record.trained_on(labels.artifact_id)
        }
        if len(held_out) > 1:
            raise ConfigError(
                "the checkpoints hold out different validation drives",
                hint="choose the frames to compare them on with --drives GLOB",
            )
        if held_out:
            validation = held_out.pop()
            chosen = [d for d in names if d in validation]
            selection = "the checkpoints' validation drives"
        else:
            chosen = names
            selection = "every drive (no checkpoint trained on these labels)"
        if not chosen:
            raise ConfigError(
                "no validation drive of the checkpoints has samples here",
                labels.path,
                hint="choose drives with --drives GLOB",
            )
    return [s for s in samples if s.drive in chosen], selection


def scored_classes(labels: LabelsReader, classes: str) -> dict[str, int]:
    """Scored class name -> class-layer value: the vehicles, or every class the labels mark."""
    if classes not in CLASS_SETS:
        raise ConfigError(f"classes {classes!r} is not one of {', '.join(CLASS_SETS)}")
    labelled = labels.dataset.get("label_config", {}).get("classes", list(VEHICLE_CLASSES))
    names = [c for c in labelled if classes == "all" or c in VEHICLE_CLASSES]
    return {name: class_layer_value(name) for name in names}


@dataclass(frozen=True)
class GroundTruth:
    """The labels' BEV layers of the scored classes, moved onto the checkpoints' grid (majority of area)."""

    labels: LabelsReader
    grid: BEVGrid
    classes: dict[str, int]

    def __call__(self, drive: str, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(moving, static, class layer) of the scored classes on the checkpoints' grid."""
        resample = GridResampler(self.labels.grid, self.grid)
        bev = self.labels.bev(drive, frame)
        moving, static = bev.of_classes(list(self.classes))
        class_layer = np.zeros(self.grid.shape, np.uint8)
        for value in self.classes.values():
            class_layer[resample(bev.class_id == value)] = value
        return resample(moving), resample(static), class_layer
