"""Counting agreement with a ground truth, once for every stage: a binary confusion and its ratios.

Used by the labeller's evaluation against synthetic ground truth (object-frames),
by training's validation and by `bevmod eval` (BEV cells). One convention
everywhere: a ratio whose denominator is 0 (an IoU with nothing predicted and
nothing to find, a precision with nothing predicted) is undefined, ``None``,
never 0 or 1; a mean over values one of which is undefined is undefined.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


def ratio(numerator: float, denominator: float) -> float | None:
    """numerator / denominator, or None when the denominator is 0 (0/0 is undefined)."""
    return float(numerator) / float(denominator) if denominator else None


def mean_defined(*values: float | None) -> float | None:
    """The mean of values that are all defined, else None (a mean over an undefined class is undefined)."""
    defined = [v for v in values if v is not None]
    return float(np.mean(defined)) if len(defined) == len(values) else None


@dataclass(frozen=True)
class Confusion:
    """Counts of one binary class: true/false positives, false negatives, true negatives."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __add__(self, other: Confusion) -> Confusion:
        return Confusion(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn, self.tn + other.tn)

    @classmethod
    def of(cls, pred: np.ndarray, gt: np.ndarray, region: np.ndarray | None = None) -> Confusion:
        """Counts of boolean masks ``pred`` against ``gt``, over ``region`` (all cells when None)."""
        pred, gt = np.asarray(pred, dtype=bool), np.asarray(gt, dtype=bool)
        if pred.shape != gt.shape:
            raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
        if region is not None:
            pred, gt = pred[region], gt[region]
        tp = int(np.count_nonzero(pred & gt))
        fp = int(np.count_nonzero(pred & ~gt))
        fn = int(np.count_nonzero(~pred & gt))
        return cls(tp, fp, fn, int(pred.size) - tp - fp - fn)

    @property
    def total(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def iou(self) -> float | None:
        return ratio(self.tp, self.tp + self.fp + self.fn)

    @property
    def negative_iou(self) -> float | None:
        """IoU of the complement class ("not this class"): TN / (TN + FP + FN)."""
        return ratio(self.tn, self.tn + self.fp + self.fn)

    @property
    def precision(self) -> float | None:
        return ratio(self.tp, self.tp + self.fp)

    @property
    def recall(self) -> float | None:
        return ratio(self.tp, self.tp + self.fn)

    def to_dict(self) -> dict[str, int]:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "tn": self.tn}


@dataclass
class ScoreHistogram:
    """Scores of positive and negative cells in ``bins`` bins: precision-recall curves, IoU at every threshold.

    A score s falls in bin floor(s * bins); at threshold k / bins a cell is
    positive when its bin is >= k.
    """

    bins: int = 100
    positives: np.ndarray = field(init=False)
    negatives: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.positives = np.zeros(self.bins, dtype=np.int64)
        self.negatives = np.zeros(self.bins, dtype=np.int64)

    def add_counts(self, positives: np.ndarray, negatives: np.ndarray) -> None:
        """Add histograms counted elsewhere (e.g. on a GPU), of this many bins."""
        self.positives += np.asarray(positives, dtype=np.int64)
        self.negatives += np.asarray(negatives, dtype=np.int64)

    def add(self, scores: np.ndarray, gt: np.ndarray) -> None:
        scores, gt = np.asarray(scores, dtype=np.float64), np.asarray(gt, dtype=bool)
        index = np.clip(np.floor(scores * self.bins).astype(np.int64), 0, self.bins - 1)
        self.positives += np.bincount(index[gt], minlength=self.bins)
        self.negatives += np.bincount(index[~gt], minlength=self.bins)

    def curve(self) -> dict[str, Any]:
        """Thresholds k/bins (k = 0 .. bins-1) with precision and recall there (None where undefined), and AP."""
        tp = np.cumsum(self.positives[::-1])[::-1]  # cells scoring in bin >= k that are positive
        fp = np.cumsum(self.negatives[::-1])[::-1]
        total = int(self.positives.sum())
        precision = [ratio(t, t + f) for t, f in zip(tp, fp, strict=True)]
        recall = [ratio(t, total) for t in tp]
        return {
            "thresholds": [k / self.bins for k in range(self.bins)],
            "precision": precision,
            "recall": recall,
            "average_precision": self._average_precision(precision, recall),
        }

    @staticmethod
    def _average_precision(precision: list[float | None], recall: list[float | None]) -> float | None:
        if not recall or recall[0] is None:
            return None  # no positive cell anywhere
        area, previous_recall = 0.0, 0.0
        for p, r in zip(reversed(precision), reversed(recall), strict=True):  # from the highest threshold down
            assert r is not None
            if p is not None and r > previous_recall:
                area += (r - previous_recall) * p
                previous_recall = r
        return area

    def ious(self) -> list[float | None]:
        """IoU at each threshold k / bins (k = 0 .. bins - 1)."""
        tp = np.cumsum(self.positives[::-1])[::-1]
        fp = np.cumsum(self.negatives[::-1])[::-1]
        fn = int(self.positives.sum()) - tp
        return [ratio(t, t + f + n) for t, f, n in zip(tp, fp, fn, strict=True)]

    def best_threshold(self) -> tuple[float, float | None]:
        """(threshold, IoU there) of the highest IoU over thresholds 1/bins .. (bins-1)/bins; the lowest on ties.

        (0.5, None) when no IoU is defined (nothing to find and nothing predicted).
        """
        ious = self.ious()
        defined = [(iou, -k) for k, iou in enumerate(ious) if iou is not None and k > 0]
        if not defined:
            return 0.5, None
        iou, k = max(defined)
        return -k / self.bins, iou
