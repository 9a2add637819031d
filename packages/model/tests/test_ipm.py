import numpy as np
import pytest
import torch

from bevmod_core.geometry import project, rot_x
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import find_drives
from bevmod_core.kitti.calib import scale_projection
from bevmod_model.ipm import (
    homography_bev_from_image,
    homography_image_from_bev,
    project_front_to_bev,
    warp_to_bev,
)

from .helpers import KITTI_P, KITTI_SIZE

GRID = BEVGrid()


def visible_road_points(P, size, camera_height, pitch, n=400, seed=0):
    """Road points inside GRID, each well inside a cell, with their image pixels; only those the camera sees."""
    rng = np.random.default_rng(seed)
    cells = rng.integers(0, [GRID.cols, GRID.rows], size=(n, 2))
    col, row = cells[:, 0] + rng.uniform(0.1, 0.9, n), cells[:, 1] + rng.uniform(0.1, 0.9, n)
    x, z = GRID.to_metric(col, row)
    p_road = np.stack([x, np.full(n, camera_height), z], axis=1)
    uv, depth = project(P, p_road @ rot_x(pitch).T)  # p_cam = rot_x(pitch) @ p_road
    seen = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < size[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < size[1])
    return x[seen], z[seen], uv[seen]


def bev_of_pixels(H_bev_image, uv):
    h = np.c_[uv, np.ones(len(uv))] @ H_bev_image.T
    return h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]


@pytest.mark.parametrize(("camera_height", "pitch"), [(1.65, 0.0), (1.65, 0.03), (1.2, -0.02)])
@pytest.mark.parametrize("size", [KITTI_SIZE, (832, 256)])
def test_a_projected_road_point_maps_back_into_its_bev_cell(camera_height, pitch, size):
    P = scale_projection(KITTI_P, KITTI_SIZE, size)
    x, z, uv = visible_road_points(P, size, camera_height, pitch)
    assert len(x) > 100  # most of the grid's near half is in view
    col, row = bev_of_pixels(homography_bev_from_image(P, GRID, camera_height, pitch), uv)
    expected_col, expected_row = GRID.to_pixel(x, z)
    np.testing.assert_allclose(col, expected_col, atol=1e-6)
    np.testing.assert_allclose(row, expected_row, atol=1e-6)
    np.testing.assert_array_equal(np.floor(row), np.floor(expected_row))


def test_the_real_kitti_calibration_maps_road_points_into_their_cells(kitti_sample):
    drive = find_drives(kitti_sample)[0]
    size = drive.image_size(2)
    P = drive.calibration.P_cam2(size)
    x, z, uv = visible_road_points(P, size, 1.65, 0.0)
    col, row = bev_of_pixels(homography_bev_from_image(P, GRID), uv)
    np.testing.assert_array_equal(np.floor(np.c_[col, row]), np.floor(np.c_[GRID.to_pixel(x, z)]))


def test_torch_batches_of_P_give_the_numpy_homography():
    P = np.stack([KITTI_P, scale_projection(KITTI_P, KITTI_SIZE, (832, 256))])
    batched = homography_image_from_bev(torch.from_numpy(P), GRID, 1.65, 0.02)
    for one, H in zip(P, batched, strict=True):
        np.testing.assert_allclose(H.numpy(), homography_image_from_bev(one, GRID, 1.65, 0.02))


def test_warp_samples_every_cell_at_the_image_of_its_road_point():
    # An image whose two channels are its own pixel coordinates: bilinear sampling returns them exactly.
    width, height = KITTI_SIZE
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32), indexing="ij"
    )
    warped = warp_to_bev(torch.stack([u, v])[None], torch.from_numpy(KITTI_P)[None], GRID)[0].numpy()
    x, z = GRID.cell_centers()
    uv, _ = project(KITTI_P, np.stack([x.ravel(), np.full(x.size, 1.65), z.ravel()], axis=1))
    uv = uv.reshape(GRID.rows, GRID.cols, 2)
    inside = (uv[..., 0] > 0) & (uv[..., 0] < width - 1) & (uv[..., 1] > 0) & (uv[..., 1] < height - 1)
    outside = (uv[..., 0] < -1) | (uv[..., 0] > width) | (uv[..., 1] > height)
    assert inside.sum() > 5000 and outside.sum() > 5000
    np.testing.assert_allclose(warped[0][inside], uv[..., 0][inside], atol=0.02)
    np.testing.assert_allclose(warped[1][inside], uv[..., 1][inside], atol=0.02)
    assert not warped[:, outside].any()


def test_cells_behind_the_camera_stay_empty_instead_of_mirroring():
    grid = BEVGrid(x_min=-10.0, x_max=10.0, z_min=-20.0, z_max=20.0, cell=0.5)
    x, z = grid.cell_centers()
    behind = z < 0
    uv, depth = project(KITTI_P, np.stack([x.ravel(), np.full(x.size, 1.65), z.ravel()], axis=1))
    mirrored = (
        (depth.reshape(x.shape) < 0) & (uv[:, 0].reshape(x.shape) > 0) & (uv[:, 0].reshape(x.shape) < KITTI_SIZE[0])
    )
    mirrored &= (uv[:, 1].reshape(x.shape) > 0) & (uv[:, 1].reshape(x.shape) < KITTI_SIZE[1])
    assert mirrored.any()  # without care, these cells would sample the image
    ones = np.ones((KITTI_SIZE[1], KITTI_SIZE[0]), dtype=np.float32)
    bev = project_front_to_bev(ones, KITTI_P, grid)
    assert not bev[behind].any()
    assert bev[~behind].any()


def test_projecting_a_front_view_label_map_keeps_its_labels_where_the_road_point_is():
    width, height = KITTI_SIZE
    labels = np.zeros((height, width), dtype=np.uint8)
    labels[250:, : width // 2] = 1  # moving on the left of the lower image
    labels[250:, width // 2 :] = 2  # static on the right
    bev = project_front_to_bev(labels, KITTI_P, GRID, mode="nearest")
    assert bev.dtype == np.uint8 and bev.shape == GRID.shape
    assert set(np.unique(bev)) == {0, 1, 2}
    x, z = GRID.cell_centers()
    uv, _ = project(KITTI_P, np.stack([x.ravel(), np.full(x.size, 1.65), z.ravel()], axis=1))
    u, v = np.round(uv[:, 0]).reshape(x.shape), np.round(uv[:, 1]).reshape(x.shape)
    seen = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    np.testing.assert_array_equal(bev[seen], labels[v[seen].astype(int), u[seen].astype(int)])
    stacked = project_front_to_bev(np.dstack([labels, labels]).astype(np.float32), KITTI_P, GRID)
    assert stacked.shape == (*GRID.shape, 2) and stacked.dtype == np.float32
