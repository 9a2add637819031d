"""The one confusion and its 0/0 convention, on hand-made masks worked out in the comments."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.metrics import Confusion, mean_defined, ratio


def test_confusion_counts_and_ratios():
    pred = np.array([[1, 1, 0], [0, 0, 0]], bool)
    gt = np.array([[1, 0, 0], [1, 0, 0]], bool)
    c = Confusion.of(pred, gt)
    assert c.to_dict() == {"tp": 1, "fp": 1, "fn": 1, "tn": 3}
    assert c.iou == pytest.approx(1 / 3)
    assert c.precision == pytest.approx(1 / 2)
    assert c.recall == pytest.approx(1 / 2)
    assert c.negative_iou == pytest.approx(3 / 5)  # not-moving: TN 3 over TN + FP + FN = 5


def test_zero_denominators_are_undefined_not_zero():
    c = Confusion.of(np.zeros(4, bool), np.zeros(4, bool))
    assert c.iou is None and c.precision is None and c.recall is None
    assert c.negative_iou == 1.0
    # nothing predicted, something there: recall 0 but precision undefined
    c = Confusion.of(np.zeros(4, bool), np.array([1, 0, 0, 0], bool))
    assert (c.iou, c.recall, c.precision) == (0.0, 0.0, None)


def test_means_and_ratios_over_undefined_values_are_undefined():
    assert ratio(0, 0) is None and ratio(1, 4) == 0.25
    assert mean_defined(0.2, 0.4) == pytest.approx(0.3)
    assert mean_defined(0.2, None) is None
    assert (Confusion(1, 0, 0, 0) + Confusion(0, 1, 1, 2)).to_dict() == {"tp": 1, "fp": 1, "fn": 1, "tn": 2}
