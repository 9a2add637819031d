"""The report's figures as PNG: the paper's Figure 5 grid, per-range bars, precision-recall curves.

matplotlib through its object API and the Agg canvas, so that no global
backend is switched and nothing needs a display.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from bevmod_core.atomic import atomic_path
from bevmod_core.grid import BEVGrid
from bevmod_core.render import bev_image
from bevmod_eval.metrics import FrameResult
from bevmod_eval.schema import Curve, RegionSummary


@dataclass(frozen=True)
class ShownFrame:
    """One column of the qualitative grid: why it was chosen, the camera frame, prediction and truth."""

    kind: str  # "good" or "hard"
    drive: str
    frame: int
    moving_iou: float | None
    image: np.ndarray  # RGB uint8
    pred_moving: np.ndarray  # bool, the grid's shape
    pred_static: np.ndarray
    gt_moving: np.ndarray
    gt_static: np.ndarray

    @property
    def title(self) -> str:
        iou = "n/a" if self.moving_iou is None else f"{self.moving_iou:.2f}"
        return f"{self.kind}: moving IoU {iou}\n{self.drive} #{self.frame}"


def choose_frames(
    results: Sequence[FrameResult], good: int = 2, hard: int = 2, min_gap: int = 10
) -> list[tuple[str, FrameResult]]:
    """Hard frames (lowest moving IoU) then good ones (highest), among frames that have a moving IoU.

    A frame has one when a moving cell is in its ground truth or prediction, so false alarms can be hard.
    Keys are (drive, frame); a frame within ``min_gap`` frames of a chosen one in the same drive is
    passed over, since neighbouring frames are near copies. Ties go to the earlier frame.
    """
    candidates = [r for r in results if r.moving_iou is not None]
    worst_first = sorted(range(len(candidates)), key=lambda i: (candidates[i].moving_iou, i))
    best_first = sorted(range(len(candidates)), key=lambda i: (-(candidates[i].moving_iou or 0.0), i))
    chosen: list[tuple[str, FrameResult]] = []
    for kind, count, order in (("hard", hard, worst_first), ("good", good, best_first)):
        taken = 0
        for i in order:
            if taken == count:
                break
            if _apart(candidates[i], [c for _, c in chosen], min_gap):
                chosen.append((kind, candidates[i]))
                taken += 1
    return chosen


def _apart(result: FrameResult, chosen: Sequence[FrameResult], min_gap: int) -> bool:
    drive, frame = result.key
    return all(drive != c.key[0] or abs(frame - c.key[1]) >= min_gap for c in chosen)


def save_png(figure: Figure, path: Path, dpi: int = 110) -> Path:
    FigureCanvasAgg(figure)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    return path


def qualitative_grid(shown: Sequence[ShownFrame], grid: BEVGrid, title: str) -> Figure:
    """Rows: camera frame, prediction, ground truth; a column per shown frame (the paper's Figure 5)."""
    if not shown:
        raise ValueError("no frame to show")
    image_h, image_w = shown[0].image.shape[:2]
    width = 3.2
    heights = [width * image_h / image_w, width * grid.rows / grid.cols, width * grid.rows / grid.cols]
    figure = Figure(figsize=(width * len(shown), sum(heights) + 0.9), layout="constrained")
    axes = figure.subplots(3, len(shown), squeeze=False, gridspec_kw={"height_ratios": heights})
    extent = (grid.x_min, grid.x_max, grid.z_min, grid.z_max)
    for column, frame in enumerate(shown):
        axes[0, column].imshow(frame.image)
        axes[0, column].set_title(frame.title, fontsize=7)
        axes[1, column].imshow(bev_image(frame.pred_moving, frame.pred_static, grid), extent=extent)
        axes[2, column].imshow(bev_image(frame.gt_moving, frame.gt_static, grid), extent=extent)
        for row in (1, 2):  # faint lines at the range bins' edges, to read distances off
            for z0, _ in grid.range_bins()[1:]:
                axes[row, column].axhline(z0, color="white", alpha=0.2, linewidth=0.5)
        for row in range(3):
            axes[row, column].set_xticks([])
            axes[row, column].set_yticks([])
    for row, name in enumerate(("camera", "prediction", "ground truth")):
        axes[row, 0].set_ylabel(name, fontsize=9)
    figure.suptitle(f"{title} — red moving, blue static, white triangle: ego", fontsize=9)
    return figure


def range_bars(
    per_range: dict[str, dict[str, RegionSummary]],
    metrics: Sequence[tuple[str, str]],
    reference: tuple[str, dict[str, float]] | None = None,
) -> Figure:
    """Grouped bars per forward range bin, a bar per checkpoint; ``per_range``: checkpoint -> bin -> summary.

    ``reference``: (label, bin -> percentage) drawn as black ticks on the first metric's plot (the paper's Table 3).
    """
    names = list(per_range)
    bins = list(next(iter(per_range.values())))
    figure = Figure(figsize=(4.2 * len(metrics), 3.2), layout="constrained")
    axes = figure.subplots(1, len(metrics), squeeze=False)[0]
    width = 0.8 / len(names)
    x = np.arange(len(bins))
    for ax, (key, label) in zip(axes, metrics, strict=True):
        for i, name in enumerate(names):
            values = [getattr(per_range[name][b], key) for b in bins]
            heights = [np.nan if v is None else 100 * v for v in values]
            offsets = x + (i - (len(names) - 1) / 2) * width
            ax.bar(offsets, heights, width, label=name)
            for offset, value in zip(offsets, values, strict=True):
                if value is None:  # nothing there and nothing predicted: say so rather than draw a zero
                    ax.text(offset, 1, "n/a", ha="center", va="bottom", fontsize=6, rotation=90)
        ax.set_xticks(x, bins, fontsize=8)
        ax.set_ylim(0, 100)
        ax.set_ylabel(f"{label} (%)")
        ax.set_xlabel("forward distance")
        ax.grid(axis="y", alpha=0.3)
    if reference is not None:
        name, percent = reference
        known = [(i, percent[b]) for i, b in enumerate(bins) if b in percent]
        if known:
            axes[0].scatter(*zip(*known, strict=True), marker="_", s=400, color="black", label=name, zorder=3)
    axes[0].legend(fontsize=7)
    return figure


def pr_curves(curves: dict[str, dict[str, Curve]], thresholds: dict[str, float]) -> Figure:
    """Precision against recall per class (moving, static), a curve per checkpoint, its operating point marked."""
    classes = list(next(iter(curves.values())))
    figure = Figure(figsize=(4.0 * len(classes), 3.6), layout="constrained")
    axes = figure.subplots(1, len(classes), squeeze=False)[0]
    for ax, cls in zip(axes, classes, strict=True):
        for name, by_class in curves.items():
            curve = by_class[cls]
            points = [
                (r, p) for r, p in zip(curve.recall, curve.precision, strict=True) if r is not None and p is not None
            ]
            if not points:
                continue
            recall, precision = np.array(points).T
            ap = curve.average_precision
            (line,) = ax.plot(recall, precision, label=f"{name} (AP {ap:.2f})" if ap is not None else name)
            k = round(thresholds[name] * len(curve.thresholds))
            if k < len(curve.thresholds) and curve.recall[k] is not None and curve.precision[k] is not None:
                ax.plot(curve.recall[k], curve.precision[k], "o", color=line.get_color())
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{cls} (dot: the decision threshold)", fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # no curve at all when the class has no positives anywhere
            ax.legend(fontsize=7, loc="lower left")
    return figure
