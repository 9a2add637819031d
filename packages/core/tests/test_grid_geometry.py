from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.errors import ConfigError
from bevmod_core.geometry import box_corners, invert, make_transform, project, rot_x, rot_y, rot_z, transform_points
from bevmod_core.grid import BEVGrid, GridResampler


def test_default_grid_is_the_papers_50_m():
    grid = BEVGrid()
    assert grid.shape == (200, 200)
    assert grid.range_bins() == [(0, 10), (10, 20), (20, 30), (30, 40), (40, 50)]


def test_grid_orientation_ego_bottom_centre_far_row_zero():
    grid = BEVGrid(cell=0.5)
    col, row = grid.to_pixel(np.array([0.0, -25.0, 24.9]), np.array([0.1, 49.9, 0.0]))
    assert (int(col[0]), int(row[0])) == (50, 99)  # just ahead of the ego: bottom row, centre column
    assert (int(col[1]), int(row[1])) == (0, 0)  # far left corner
    assert int(col[2]) == 99 and int(row[2]) == 100  # z = 0 is the bottom edge, outside the last row


def test_grid_round_trip_and_centres():
    grid = BEVGrid(x_min=-10, x_max=10, z_min=0, z_max=30, cell=0.25)
    x, z = grid.cell_centers()
    assert x.shape == grid.shape
    col, row = grid.to_pixel(x, z)
    np.testing.assert_allclose(col % 1, 0.5)
    np.testing.assert_allclose(row % 1, 0.5)
    np.testing.assert_allclose(grid.to_metric(col, row), (x, z))
    assert BEVGrid.from_dict(grid.to_dict()) == grid


@pytest.mark.parametrize("bad", [dict(cell=0), dict(x_max=-30), dict(cell=0.3)])
def test_invalid_grids_are_refused(bad):
    with pytest.raises(ConfigError):
        BEVGrid(**bad)


def test_rigid_transforms():
    T = make_transform(rot_z(0.3) @ rot_y(-0.2) @ rot_x(0.1), [1, 2, 3])
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    p = np.array([[1.0, 0, 0]])
    np.testing.assert_allclose(
        transform_points(make_transform(rot_z(np.pi / 2), [0, 0, 0]), p), [[0, 1, 0]], atol=1e-12
    )


def test_projection_and_box():
    P = np.array([[100.0, 0, 50, 0], [0, 100, 20, 0], [0, 0, 1, 0]])
    uv, depth = project(P, np.array([[1.0, 0.5, 10.0]]))
    np.testing.assert_allclose(uv, [[60.0, 25.0]])
    assert depth[0] == 10.0
    corners = box_corners(np.array([4.0, 2.0, 1.5]))
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners.min(0), [-2, -1, 0])
    np.testing.assert_allclose(corners.max(0), [2, 1, 1.5])


def test_resampler_passes_the_same_grid_through_and_takes_the_majority_of_area():
    fine = BEVGrid(cell=0.25)
    layer = np.zeros(fine.shape, dtype=bool)
    assert GridResampler(fine, fine)(layer) is layer
    layer[0:2, 0:2] = [[True, True], [False, False]]  # half of the coarse cell (0, 0)
    layer[0:2, 2:4] = [[True, False], [False, False]]  # a quarter of (0, 1)
    coarse = GridResampler(fine, BEVGrid(cell=0.5))(layer)
    assert coarse.shape == (100, 100)
    assert coarse[0, 0] and not coarse[0, 1] and coarse.sum() == 1


def test_resampler_crops_a_smaller_aligned_grid():
    fine = BEVGrid(cell=0.25)
    layer = np.zeros(fine.shape, dtype=bool)
    row, col = 80, 60  # x = -10.. -9.75 m, z = 29.75..30 m
    layer[row, col] = True
    near = BEVGrid(x_min=-12.5, x_max=12.5, z_min=0.0, z_max=30.0, cell=0.25)
    cropped = GridResampler(fine, near)(layer)
    assert cropped.shape == near.shape and cropped[row - 80, col - 50]


@pytest.mark.parametrize(
    "target",
    [BEVGrid(cell=0.3, x_min=-24.0, x_max=24.0, z_max=48.0), BEVGrid(x_min=-25.1, x_max=24.9), BEVGrid(z_max=60.0)],
    ids=["cell-not-a-multiple", "edges-between-cells", "outside-the-extent"],
)
def test_resampler_refuses_a_grid_that_is_no_coarsening(target):
    with pytest.raises(ConfigError, match="not a coarsening"):
        GridResampler(BEVGrid(), target)
