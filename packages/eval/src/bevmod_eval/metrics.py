"""The metrics: pure numpy, unit-tested on hand-made masks (the nuScenes-devkit way).

Everything is counted in BEV cells. A prediction is two probability maps,
moving and static, each thresholded on its own (the network has one sigmoid
per output channel, so a cell may be both). Conventions, all declared here
and in the package README:

- accumulated IoU: TP, FP, FN summed over every cell of every frame, then
  TP / (TP + FP + FN) once; this is the semantic-segmentation mIoU's IoU.
- per-frame mean moving IoU: the moving IoU of each frame, averaged over
  frames. A frame with no moving cell in ground truth *and* prediction has
  no IoU (0/0): it is skipped and counted in ``frames_empty``. A frame with
  moving cells in only one of the two scores 0.
- two-class mean: the mean of the accumulated moving and static IoUs (the
  paper's output classes); moving/background mean: the mean of the moving
  IoU and the IoU of "not moving" (the other reading of a binary mIoU).
- precision TP / (TP + FP), recall TP / (TP + FN).
- a ratio whose denominator is 0 is undefined: ``None`` in summaries (`bevmod_core.metrics`, the
  one convention of every stage).
- per range: the same, on the grid rows whose cell centres lie in each
  forward bin [z0, z1) of ``BEVGrid.range_bins``.
- per class: the prediction has no class, so a class's IoU is scored on
  the cells of that class and the cells of no object, the cells of other
  objects ignored; its recalls (moving and static) use that class's cells
  only.
- precision-recall curves: scores binned at 1/bins (a score s falls in bin
  floor(s * bins)); at threshold k / bins a cell is positive when its bin
  is >= k. Average precision is the step-wise area sum((R_k - R_k+1) P_k).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bevmod_core.grid import BEVGrid
from bevmod_core.metrics import Confusion, ScoreHistogram, mean_defined, ratio
from bevmod_eval.schema import ClassSummary, Curve, MetricsSummary, RegionSummary


@dataclass
class RegionScore:
    """Moving and static confusions of one region of the grid, accumulated over frames."""

    moving: Confusion = field(default_factory=Confusion)
    static: Confusion = field(default_factory=Confusion)
    frame_moving_ious: list[float] = field(default_factory=list)
    frames_empty: int = 0

    def add(
        self, pred_moving: np.ndarray, pred_static: np.ndarray, gt_moving: np.ndarray, gt_static: np.ndarray
    ) -> float | None:
        """Add one frame (boolean masks of the region); return its moving IoU, None when empty in both."""
        moving = Confusion.of(pred_moving, gt_moving)
        self.moving += moving
        self.static += Confusion.of(pred_static, gt_static)
        frame_iou = moving.iou
        if frame_iou is None:
            self.frames_empty += 1
        else:
            self.frame_moving_ious.append(frame_iou)
        return frame_iou

    def summary(self) -> RegionSummary:
        return RegionSummary(
            moving_iou=self.moving.iou,
            static_iou=self.static.iou,
            mean_iou_moving_static=mean_defined(self.moving.iou, self.static.iou),
            mean_iou_moving_background=mean_defined(self.moving.iou, self.moving.negative_iou),
            frame_mean_moving_iou=float(np.mean(self.frame_moving_ious)) if self.frame_moving_ious else None,
            moving_precision=self.moving.precision,
            moving_recall=self.moving.recall,
            static_precision=self.static.precision,
            static_recall=self.static.recall,
            frames_scored=len(self.frame_moving_ious),
            frames_empty=self.frames_empty,
            cells={"moving": self.moving.to_dict(), "static": self.static.to_dict()},
        )


@dataclass
class ClassScore:
    """Per-class counts: IoU on this class's cells plus the cells of no object; recalls on this class's cells."""

    moving: Confusion = field(default_factory=Confusion)
    static: Confusion = field(default_factory=Confusion)
    moving_cells: int = 0
    moving_hits: int = 0
    static_cells: int = 0
    static_hits: int = 0

    def add(
        self,
        pred_moving: np.ndarray,
        pred_static: np.ndarray,
        gt_moving: np.ndarray,
        gt_static: np.ndarray,
        gt_class: np.ndarray,
        class_id: int,
    ) -> None:
        this_class = gt_class == class_id
        region = this_class | (gt_class == 0)
        self.moving += Confusion.of(pred_moving, gt_moving, region)
        self.static += Confusion.of(pred_static, gt_static, region)
        moving_cells, static_cells = gt_moving & this_class, gt_static & this_class
        self.moving_cells += int(np.count_nonzero(moving_cells))
        self.moving_hits += int(np.count_nonzero(moving_cells & pred_moving))
        self.static_cells += int(np.count_nonzero(static_cells))
        self.static_hits += int(np.count_nonzero(static_cells & pred_static))

    def summary(self) -> ClassSummary:
        return ClassSummary(
            moving_iou=self.moving.iou,
            static_iou=self.static.iou,
            mean_iou_moving_static=mean_defined(self.moving.iou, self.static.iou),
            moving_recall=ratio(self.moving_hits, self.moving_cells),
            static_recall=ratio(self.static_hits, self.static_cells),
            moving_cells=self.moving_cells,
            static_cells=self.static_cells,
        )


def range_rows(grid: BEVGrid, step: float = 10.0) -> list[tuple[str, slice]]:
    """(label, row slice) per forward bin [z0, z1): the rows whose cell centres lie in the bin."""
    _, z = grid.to_metric(np.zeros(grid.rows), np.arange(grid.rows) + 0.5)
    bins = []
    for z0, z1 in grid.range_bins(step):
        rows = np.flatnonzero((z >= z0) & (z < z1))
        label = f"{z0:g}-{z1:g} m"
        bins.append((label, slice(int(rows[0]), int(rows[-1]) + 1) if rows.size else slice(0, 0)))
    return bins


@dataclass(frozen=True)
class FrameResult:
    """What one frame scored, kept so that the report can pick good and hard frames."""

    key: Any
    moving_iou: float | None
    gt_moving_cells: int
    pred_moving_cells: int


class BevMetrics:
    """Accumulates every metric of the report over the frames of one checkpoint's evaluation."""

    def __init__(
        self,
        grid: BEVGrid,
        classes: dict[str, int],
        threshold: float = 0.5,
        range_step: float = 10.0,
        pr_bins: int = 100,
    ):
        """``classes``: class name -> value of the ground-truth class layer (0 is no object)."""
        self.grid = grid
        self.classes = dict(classes)
        self.threshold = threshold
        self.range_step = range_step
        self.overall = RegionScore()
        self.ranges = {label: (rows, RegionScore()) for label, rows in range_rows(grid, range_step)}
        self.per_class = {name: ClassScore() for name in self.classes}
        self.pr = {"moving": ScoreHistogram(pr_bins), "static": ScoreHistogram(pr_bins)}
        self.frames: list[FrameResult] = []

    def add(
        self,
        key: Any,
        prob_moving: np.ndarray,
        prob_static: np.ndarray,
        gt_moving: np.ndarray,
        gt_static: np.ndarray,
        gt_class: np.ndarray,
    ) -> FrameResult:
        """Score one frame: probabilities in [0, 1] and ground-truth layers, all of the grid's shape."""
        for name, array in (
            ("prob_moving", prob_moving),
            ("prob_static", prob_static),
            ("gt_moving", gt_moving),
            ("gt_static", gt_static),
            ("gt_class", gt_class),
        ):
            if array.shape != self.grid.shape:
                raise ValueError(f"{name} has shape {array.shape}, the grid is {self.grid.shape}")
        gt_moving, gt_static = np.asarray(gt_moving, bool), np.asarray(gt_static, bool)
        pred_moving, pred_static = prob_moving >= self.threshold, prob_static >= self.threshold
        frame_iou = self.overall.add(pred_moving, pred_static, gt_moving, gt_static)
        for rows, score in self.ranges.values():
            score.add(pred_moving[rows], pred_static[rows], gt_moving[rows], gt_static[rows])
        for name, class_id in self.classes.items():
            self.per_class[name].add(pred_moving, pred_static, gt_moving, gt_static, gt_class, class_id)
        self.pr["moving"].add(prob_moving, gt_moving)
        self.pr["static"].add(prob_static, gt_static)
        result = FrameResult(key, frame_iou, int(gt_moving.sum()), int(pred_moving.sum()))
        self.frames.append(result)
        return result

    def conventions(self) -> dict[str, Any]:
        """The conventions these numbers follow, for the report's meta block."""
        return {
            "unit": "BEV cells",
            "decision_threshold": self.threshold,
            "decision": "each output channel (moving, static) thresholded on its own: prob >= threshold",
            "accumulated_iou": "TP, FP, FN summed over all cells of all frames, then TP / (TP + FP + FN)",
            "frame_mean_moving_iou": "mean over frames of the frame's moving IoU; frames with no moving cell in "
            "ground truth and prediction are skipped and counted (frames_empty); one-sided empty frames score 0",
            "mean_iou_moving_static": "mean of the accumulated moving and static IoUs",
            "mean_iou_moving_background": "mean of the accumulated moving IoU and the IoU of not-moving cells",
            "undefined": "a ratio with denominator 0 is null",
            "per_range": f"rows whose cell centre lies in each forward bin [z0, z1) of {self.range_step:g} m",
            "per_class": "IoU over the class's cells plus cells of no object (other objects' cells ignored); "
            "recalls over the class's cells",
            "class_layer_values": self.classes,
            "pr_curves": f"scores binned at 1/{self.pr['moving'].bins}; positive when bin >= threshold bin; "
            "AP = sum((R_k - R_k+1) * P_k)",
        }

    def summary(self) -> MetricsSummary:
        return MetricsSummary(
            overall=self.overall.summary(),
            per_range={label: score.summary() for label, (_, score) in self.ranges.items()},
            per_class={name: score.summary() for name, score in self.per_class.items()},
            pr_curves={name: Curve(**histogram.curve(), iou=histogram.ious()) for name, histogram in self.pr.items()},
            frames=len(self.frames),
        )
