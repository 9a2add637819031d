"""The one confusion and its 0/0 convention, on hand-made masks worked out in the comments."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.metrics import Confusion, ScoreHistogram, mean_defined, ratio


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


def test_iou_at_every_threshold_and_the_best_one():
    scores = ScoreHistogram(bins=4)
    # positives score 0.9, 0.9, 0.3; negatives 0.6, 0.1 -> at 0.75: TP 2 FN 1 FP 0 (2/3); at 0.5: TP 2 FP 1 FN 1 (1/2);
    # at 0.25: TP 3 FP 1 (3/4); at 0: TP 3 FP 2 (3/5)
    scores.add(np.array([0.9, 0.9, 0.3, 0.6, 0.1]), np.array([1, 1, 1, 0, 0], bool))
    assert scores.ious() == [pytest.approx(3 / 5), pytest.approx(3 / 4), pytest.approx(1 / 2), pytest.approx(2 / 3)]
    assert scores.best_threshold() == (0.25, pytest.approx(3 / 4))
    assert ScoreHistogram(bins=4).best_threshold() == (0.5, None)  # nothing anywhere: undefined, the default kept


def test_precision_recall_curve_and_average_precision():
    pr = ScoreHistogram(bins=4)
    # bins: 0.9 -> 3, 0.6 -> 2, 0.3 -> 1, 0.1 -> 0
    pr.add(np.array([0.9, 0.6, 0.3, 0.1]), np.array([True, False, True, False]))
    curve = pr.curve()
    assert curve["thresholds"] == [0.0, 0.25, 0.5, 0.75]
    assert curve["precision"] == pytest.approx([2 / 4, 2 / 3, 1 / 2, 1])
    assert curve["recall"] == pytest.approx([1, 1, 1 / 2, 1 / 2])
    # recall 0 -> 1/2 at precision 1, 1/2 -> 1 at precision 2/3 (as sklearn's average_precision_score)
    assert curve["average_precision"] == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)


def test_precision_recall_edges():
    pr = ScoreHistogram(bins=4)
    pr.add(np.array([1.0, 0.5]), np.array([True, True]))  # 1.0 falls in the last bin, 0.5 in bin 2
    assert pr.positives.tolist() == [0, 0, 1, 1]
    curve = pr.curve()
    assert curve["precision"][-1] == 1.0 and curve["recall"][-1] == 0.5
    empty_pr = ScoreHistogram(bins=4)
    empty_pr.add(np.array([0.2]), np.array([False]))
    assert empty_pr.curve()["average_precision"] is None  # no positive cell: AP undefined
    assert empty_pr.curve()["recall"] == [None] * 4
