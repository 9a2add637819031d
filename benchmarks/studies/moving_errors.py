"""Where a checkpoint's moving-class errors lie: wrong motion, wrong extent or place, or nothing near.

    python -m benchmarks.studies.moving_errors demo/runs/depth/best.pt \\
        --labels demo/labels.mcap --flow demo/flow.h5 --drives '*_032[1-9]_sync' --drives '*_03[34]?_sync' \\
        --drives '*_035[0-2]_sync'

At the checkpoint's threshold, on every frame of the given drives (vehicles,
as `bevmod eval` scores them), the moving cells it gets wrong are split:

- false positives: on a static vehicle (the motion decided wrongly), within
  ``--margin`` metres (2 unless told) of a moving vehicle (its extent or
  placement), or elsewhere (a placement off by more, or nothing there);
- misses: predicted static (the motion decided wrongly), within the margin of
  a moving prediction (extent or placement), or with no moving prediction near.

Each line gives the cells and their share of their kind, and the moving IoU
that would follow if that part alone were right (``tp / (tp + fp + fn)`` with
the part moved from the errors to the hits or dropped): an upper bound on what
fixing it is worth. Last, whether the errors are a bias: the moving IoU with
every prediction shifted by whole cells (up to 2 each way), the best shift
beside no shift.
"""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np

from benchmarks.common import ScoredFrames, argument_parser, machine


def near(mask: np.ndarray, cells: int) -> np.ndarray:
    """The cells within ``cells`` (Chebyshev distance) of ``mask``."""
    kernel = np.ones((2 * cells + 1, 2 * cells + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def shifted(mask: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """``mask`` moved by ``rows`` (down: nearer the camera) and ``cols`` (right), what comes in empty."""
    out = np.zeros_like(mask)
    h, w = mask.shape
    out[max(rows, 0) : h + min(rows, 0), max(cols, 0) : w + min(cols, 0)] = mask[
        max(-rows, 0) : h + min(-rows, 0), max(-cols, 0) : w + min(-cols, 0)
    ]
    return out


SHIFTS = [(r, c) for r in range(-2, 3) for c in range(-2, 3)]


def main() -> None:
    parser = argument_parser(__doc__)
    parser.add_argument("--margin", type=float, default=2.0, help="metres")
    args = parser.parse_args()
    frames = ScoredFrames(args)
    margin = round(args.margin / frames.grid.cell)
    n: Counter[str] = Counter()
    overlap: Counter[tuple[int, int]] = Counter()  # per shift: intersection, union
    union: Counter[tuple[int, int]] = Counter()
    for frame in frames:
        moving = frame.probability[0] >= frames.threshold
        static = frame.probability[1] >= frames.threshold
        false_positive, missed = moving & ~frame.moving, frame.moving & ~moving
        near_truth, near_prediction = near(frame.moving, margin), near(moving, margin)
        n["hit"] += int((moving & frame.moving).sum())
        n["fp: on a static vehicle"] += int((false_positive & frame.static).sum())
        n["fp: near a moving vehicle"] += int((false_positive & ~frame.static & near_truth).sum())
        n["fp: elsewhere"] += int((false_positive & ~frame.static & ~near_truth).sum())
        n["miss: predicted static"] += int((missed & static).sum())
        n["miss: near a moving prediction"] += int((missed & ~static & near_prediction).sum())
        n["miss: nothing near"] += int((missed & ~static & ~near_prediction).sum())
        for shift in SHIFTS:
            moved = shifted(moving, *shift)
            overlap[shift] += int((moved & frame.moving).sum())
            union[shift] += int((moved | frame.moving).sum())
    fp = sum(v for k, v in n.items() if k.startswith("fp"))
    fn = sum(v for k, v in n.items() if k.startswith("miss"))
    if n["hit"] + fp + fn == 0:
        raise SystemExit(f"no moving cell, true or predicted, on the {len(frames.samples)} frames of those drives")

    def iou_if_right(*parts: str) -> float:
        """The moving IoU with ``parts`` put right: a miss becomes a hit, a false positive goes."""
        hits = n["hit"] + sum(n[p] for p in parts if p.startswith("miss"))
        return hits / (n["hit"] + fp + fn - sum(n[p] for p in parts if p.startswith("fp")))

    print(machine())
    print(
        f"{args.checkpoint}: {len(frames.samples)} frames, threshold {frames.threshold:.2f}, margin {args.margin:g} m"
    )
    print(f"moving IoU {iou_if_right():.3f}: {n['hit']} hits, {fp} false positives, {fn} misses")
    for kind, total in (("fp", fp), ("miss", fn)):
        for key in (k for k in n if k.startswith(kind)):
            print(
                f"{key:32s} {n[key]:7d} cells  {n[key] / max(total, 1):5.1%}  moving IoU were it right: "
                f"{iou_if_right(key):.3f}"
            )
    motion = ("fp: on a static vehicle", "miss: predicted static")
    place = ("fp: near a moving vehicle", "miss: near a moving prediction")
    print(f"{'both motion parts':32s} {'':19s} moving IoU were they right: {iou_if_right(*motion):.3f}")
    print(f"{'both near parts':32s} {'':19s} moving IoU were they right: {iou_if_right(*place):.3f}")
    best = max(SHIFTS, key=lambda shift: overlap[shift] / union[shift])
    print(
        f"best whole-cell shift of the predictions: {best[0]} rows (+: nearer), {best[1]} columns (+: right), moving "
        f"IoU {overlap[best] / union[best]:.3f} against {overlap[0, 0] / union[0, 0]:.3f} unshifted"
    )


if __name__ == "__main__":
    main()
