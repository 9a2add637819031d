"""The frames of some drives through a checkpoint's `Predictor`, with their ground truth: for the error analyses.

`recall_by_class.py` and `moving_errors.py` read a checkpoint's decisions
frame by frame in ways `bevmod eval`'s report does not; both take them from
here, made as `bevmod eval` makes them (its `EvalFrames` inputs, its
`GroundTruth` of the vehicles on the checkpoint's grid).
"""

from __future__ import annotations

import argparse
import fnmatch
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.labels import LabelsReader, class_layer_value
from bevmod_core.samples import usable_samples
from bevmod_eval.scoring import EvalFrames
from bevmod_eval.selection import GroundTruth
from bevmod_model import Checkpoint, Predictor, load_checkpoint


def argument_parser(description: str | None) -> argparse.ArgumentParser:
    """The options every analysis takes (a checkpoint, its labels and flow, the drives); a script adds its own."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--labels", type=Path, required=True)
    parser.add_argument("--flow", type=Path, required=True)
    parser.add_argument("--drives", action="append", required=True, help="drive names or globs")
    return parser


@dataclass(frozen=True)
class ScoredFrame:
    probability: np.ndarray  # float32 (2, rows, cols): moving, static
    moving: np.ndarray  # bool (rows, cols), the vehicles' ground truth
    static: np.ndarray
    classes: np.ndarray  # uint8 class layer (`class_layer_value`)


class ScoredFrames:
    """``for frame in ScoredFrames(args)``: every frame of the drives, batched through the network (precision auto)."""

    def __init__(self, args: argparse.Namespace):
        self.checkpoint: Checkpoint = load_checkpoint(args.checkpoint)
        self.threshold = self.checkpoint.record.threshold
        self.labels, self.flow = LabelsReader(args.labels), FlowCacheReader(args.flow)
        self.samples = [
            s for s in usable_samples(self.labels, self.flow) if any(fnmatch.fnmatch(s.drive, g) for g in args.drives)
        ]
        self.grid = self.checkpoint.config.grid

    def __iter__(self) -> Iterator[ScoredFrame]:
        predictor = Predictor(self.checkpoint, "cpu", "auto")
        truth = GroundTruth(self.labels, self.grid, {name: class_layer_value(name) for name in VEHICLE_CLASSES})
        frames = EvalFrames(self.labels, self.flow, self.samples, self.checkpoint.config)
        for start in range(0, len(self.samples), 8):
            items = [frames[i] for i in range(start, min(start + 8, len(self.samples)))]
            probability = predictor.batch({key: torch.stack([x[key] for x in items]) for key in items[0]})[0]
            for k, sample in enumerate(self.samples[start : start + len(items)]):
                moving, static, classes = truth(sample.drive, sample.frame)
                yield ScoredFrame(probability[k].float().numpy(), moving, static, classes)
