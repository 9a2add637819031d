"""The metric conventions, each on a hand-made mask whose answer is worked out by hand in the comment."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.grid import BEVGrid
from bevmod_eval.metrics import BevMetrics, RegionScore, range_rows

# A 4 x 4 grid: forward 0-4 m in 1 m cells, rows 0-1 are 2-4 m, rows 2-3 are 0-2 m.
GRID = BEVGrid(x_min=-2, x_max=2, z_min=0, z_max=4, cell=1)
NO_CLASS = np.zeros(GRID.shape, np.uint8)


def mask(*cells: tuple[int, int]) -> np.ndarray:
    m = np.zeros(GRID.shape, bool)
    for r, c in cells:
        m[r, c] = True
    return m


def empty() -> np.ndarray:
    return np.zeros(GRID.shape, bool)


def test_accumulated_and_per_frame_means_differ_and_empty_frames_are_skipped_and_counted():
    score = RegionScore()
    big = mask((0, 0), (0, 1), (1, 0), (1, 1))
    # frame A: 4 cells, all found -> IoU 1
    assert score.add(big, empty(), big, empty()) == 1.0
    # frame B: 1 cell, predicted 1 cell beside it -> IoU 0
    assert score.add(mask((3, 3)), empty(), mask((3, 2)), empty()) == 0.0
    # frame C: empty in ground truth and prediction -> no IoU, skipped
    assert score.add(empty(), empty(), empty(), empty()) is None
    # frame D: nothing there, one false positive -> IoU 0, scored
    assert score.add(mask((2, 2)), empty(), empty(), empty()) == 0.0
    s = score.summary()
    # accumulated: TP 4, FP 1 + 1, FN 1 -> 4 / 7
    assert s.moving_iou == pytest.approx(4 / 7)
    assert s.frame_mean_moving_iou == pytest.approx((1 + 0 + 0) / 3)
    assert (s.frames_scored, s.frames_empty) == (3, 1)
    assert s.moving_precision == pytest.approx(4 / 6)
    assert s.moving_recall == pytest.approx(4 / 5)
    # no static cell anywhere, predicted or true: static IoU and the two-class mean are undefined
    assert s.static_iou is None and s.mean_iou_moving_static is None


def test_two_class_and_moving_background_means():
    score = RegionScore()
    # moving: TP 1, FN 1 -> 1/2; static: exact -> 1; 16 cells, not-moving: TN 14, FN 1 -> 14/15
    score.add(mask((0, 0)), mask((3, 3)), mask((0, 0), (0, 1)), mask((3, 3)))
    s = score.summary()
    assert s.moving_iou == 0.5 and s.static_iou == 1.0
    assert s.mean_iou_moving_static == pytest.approx(0.75)
    assert s.mean_iou_moving_background == pytest.approx((0.5 + 14 / 15) / 2)


def test_channels_are_thresholded_independently_at_or_above_the_threshold():
    metrics = BevMetrics(GRID, classes={})
    prob_moving = np.zeros(GRID.shape)
    prob_moving[0, 0] = 0.5  # exactly the threshold: positive
    prob_moving[0, 1] = 0.4999  # below: negative
    prob_static = prob_moving.copy()  # the same cell predicted moving and static counts in both
    metrics.add("f", prob_moving, prob_static, mask((0, 0), (0, 1)), mask((0, 0)), NO_CLASS)
    s = metrics.summary().overall
    assert s.cells["moving"] == {"tp": 1, "fp": 0, "fn": 1, "tn": 14}
    assert s.cells["static"] == {"tp": 1, "fp": 0, "fn": 0, "tn": 15}


def test_range_rows_use_cell_centres():
    assert range_rows(GRID, 2.0) == [("0-2 m", slice(2, 4)), ("2-4 m", slice(0, 2))]
    # 2 m cells, centres at z = 5, 3, 1; 4 m bins [0, 4) and [4, 6): rows 1-2 and row 0
    coarse = BEVGrid(x_min=-2, x_max=2, z_min=0, z_max=6, cell=2)
    assert range_rows(coarse, 4.0) == [("0-4 m", slice(1, 3)), ("4-6 m", slice(0, 1))]
    default = range_rows(BEVGrid())
    assert [label for label, _ in default] == ["0-10 m", "10-20 m", "20-30 m", "30-40 m", "40-50 m"]
    assert default[0][1] == slice(160, 200) and default[-1][1] == slice(0, 40)  # near range at the bottom


def test_per_range_scores_only_their_rows():
    metrics = BevMetrics(GRID, classes={}, range_step=2.0)
    gt = mask((0, 0), (3, 0))  # one far cell (2-4 m), one near cell (0-2 m)
    pred = mask((0, 0), (2, 3))  # far cell found; near cell missed, a near false positive
    metrics.add("f", pred.astype(float), np.zeros(GRID.shape), gt, empty(), NO_CLASS)
    ranges = metrics.summary().per_range
    assert ranges["2-4 m"].moving_iou == 1.0
    assert ranges["0-2 m"].moving_iou == 0.0
    assert ranges["0-2 m"].cells["moving"] == {"tp": 0, "fp": 1, "fn": 1, "tn": 6}
    assert metrics.summary().overall.moving_iou == pytest.approx(1 / 3)


def test_per_class_ignores_other_objects_cells():
    car, van = 1, 2
    gt_class = np.zeros(GRID.shape, np.uint8)
    gt_class[0, 0:2] = car  # two moving car cells
    gt_class[2, 0] = van  # one moving van cell
    gt_class[3, 0] = van  # one static van cell
    gt_moving = mask((0, 0), (0, 1), (2, 0))
    gt_static = mask((3, 0))
    # predicted moving: both car cells, one background cell, and the static van cell
    pred_moving = mask((0, 0), (0, 1), (1, 3), (3, 0))
    metrics = BevMetrics(GRID, classes={"Car": car, "Van": van})
    metrics.add("f", pred_moving.astype(float), np.zeros(GRID.shape), gt_moving, gt_static, gt_class)
    per_class = metrics.summary().per_class
    # car: region = car cells + background; TP 2, FP 1 (background), FN 0 -> 2/3; the van cells are ignored
    assert per_class["Car"].moving_iou == pytest.approx(2 / 3)
    assert per_class["Car"].moving_recall == 1.0
    # van: TP 0, FN 1 (moving van), FP 2 (background + static van predicted moving) -> 0
    assert per_class["Van"].moving_iou == 0.0
    assert per_class["Van"].moving_recall == 0.0
    assert per_class["Van"].static_recall == 0.0  # the static van cell was not predicted static
    assert (per_class["Van"].moving_cells, per_class["Van"].static_cells) == (1, 1)


def test_frame_results_and_shape_checks():
    metrics = BevMetrics(GRID, classes={})
    result = metrics.add(
        ("d", 3), mask((0, 0)).astype(float), np.zeros(GRID.shape), mask((0, 0), (0, 1)), empty(), NO_CLASS
    )
    assert (result.key, result.moving_iou, result.gt_moving_cells, result.pred_moving_cells) == (("d", 3), 0.5, 2, 1)
    assert metrics.summary().frames == 1
    with pytest.raises(ValueError, match="grid"):
        metrics.add("bad", np.zeros((3, 4)), np.zeros(GRID.shape), empty(), empty(), NO_CLASS)
