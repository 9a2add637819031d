"""Moving recall per vehicle class, near and far: where a checkpoint misses which vehicles.

    python -m benchmarks.studies.recall_by_class reproduction/runs/depth/best.pt \\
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

import numpy as np

from benchmarks.common import ScoredFrames, argument_parser, machine
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.labels import class_layer_value


def main() -> None:
    parser = argument_parser(__doc__)
    parser.add_argument("--near", type=float, default=30.0, help="metres of forward distance")
    args = parser.parse_args()
    frames = ScoredFrames(args)
    grid = frames.grid
    forward = grid.z_max - (np.arange(grid.rows) + 0.5) * grid.cell  # row 0 is the far edge
    near = (forward < args.near)[:, None]
    counts = {(name, part): [0, 0] for name in VEHICLE_CLASSES for part in ("near", "far")}  # cells, found
    for frame in frames:
        found = frame.probability[0] >= frames.threshold
        for name in VEHICLE_CLASSES:
            for part, where in (("near", near), ("far", ~near)):
                cells = frame.moving & (frame.classes == class_layer_value(name)) & where
                counts[name, part][0] += int(cells.sum())
                counts[name, part][1] += int((cells & found).sum())
    print(machine())
    print(f"{args.checkpoint}: {len(frames.samples)} frames, threshold {frames.threshold:.2f}")
    for (name, part), (cells, found) in counts.items():
        span = f"< {args.near:g} m" if part == "near" else f">= {args.near:g} m"
        recall = f"{found / cells:.2f}" if cells else "undefined"
        print(f"{name:6s} {span:8s} moving cells {cells:6d}  recall {recall}")


if __name__ == "__main__":
    main()
