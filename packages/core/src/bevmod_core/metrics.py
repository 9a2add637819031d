"""Counting agreement with a ground truth, once for every stage: a binary confusion and its ratios.

Used by the labeller's evaluation against synthetic ground truth (object-frames),
by training's validation and by `bevmod eval` (BEV cells). One convention
everywhere: a ratio whose denominator is 0 (an IoU with nothing predicted and
nothing to find, a precision with nothing predicted) is undefined, ``None``,
never 0 or 1; a mean over values one of which is undefined is undefined.
"""

from __future__ import annotations

from dataclasses import dataclass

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
