"""Moving recall per vehicle class, near and far: where a checkpoint misses which vehicles.

    python benchmarks/recall_by_class.py reproduction/runs/depth/best.pt \\
        --labels reproduction/labels.mcap --flow reproduction/flow.h5 \\
        --drives '*_061[3-9]_sync' --drives '*_062?_sync' --drives '*_063[0-6]_sync'

`bevmod eval` reports a class's IoU over its cells plus the empty ones (the
prediction has no class, so every false positive counts against each class)
and its recall over all ranges. This splits the recall of the moving cells of
each class at ``--near`` metres of forward distance (30 unless told), at the
checkpoint's threshold, on the frames of the given drives, and prints how many
cells each part holds.
"""

from __future__ import annotations

import argparse
import fnmatch
from pathlib import Path

import numpy as np
import torch
from bench_model import machine

from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.labels import LabelsReader, class_layer_value
from bevmod_core.samples import usable_samples
from bevmod_eval.scoring import EvalFrames
from bevmod_eval.selection import GroundTruth
from bevmod_model import Predictor, load_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--labels", type=Path, required=True)
    parser.add_argument("--flow", type=Path, required=True)
    parser.add_argument("--drives", action="append", required=True, help="drive names or globs")
    parser.add_argument("--near", type=float, default=30.0, help="metres of forward distance")
    args = parser.parse_args()
    checkpoint = load_checkpoint(args.checkpoint)
    predictor = Predictor(checkpoint, "cpu", "auto")
    labels, flow = LabelsReader(args.labels), FlowCacheReader(args.flow)
    samples = [s for s in usable_samples(labels, flow) if any(fnmatch.fnmatch(s.drive, g) for g in args.drives)]
    grid = checkpoint.config.grid
    truth = GroundTruth(labels, grid, {name: class_layer_value(name) for name in VEHICLE_CLASSES})
    frames = EvalFrames(labels, flow, samples, checkpoint.config)
    forward = grid.z_max - (np.arange(grid.rows) + 0.5) * grid.cell  # row 0 is the far edge
    near = (forward < args.near)[:, None]
    counts = {(name, part): [0, 0] for name in VEHICLE_CLASSES for part in ("near", "far")}  # cells, found
    for start in range(0, len(samples), 8):
        items = [frames[i] for i in range(start, min(start + 8, len(samples)))]
        probability = predictor.batch({key: torch.stack([x[key] for x in items]) for key in items[0]})[0]
        for k, sample in enumerate(samples[start : start + len(items)]):
            moving, _, classes = truth(sample.drive, sample.frame)
            found = probability[k, 0].float().numpy() >= checkpoint.record.threshold
            for name in VEHICLE_CLASSES:
                for part, where in (("near", near), ("far", ~near)):
                    cells = moving & (classes == class_layer_value(name)) & where
                    counts[name, part][0] += int(cells.sum())
                    counts[name, part][1] += int((cells & found).sum())
    print(machine())
    print(f"{args.checkpoint}: {len(samples)} frames, threshold {checkpoint.record.threshold:.2f}")
    for (name, part), (cells, found) in counts.items():
        span = f"< {args.near:g} m" if part == "near" else f">= {args.near:g} m"
        recall = f"{found / cells:.2f}" if cells else "undefined"
        print(f"{name:6s} {span:8s} moving cells {cells:6d}  recall {recall}")


if __name__ == "__main__":
    main()
