"""Footprints on the BEV grid, the field-of-view rule, and front-view painting order, on hand-made boxes."""

from __future__ import annotations

import numpy as np

from bevmod_core.geometry import make_transform, rot_y
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import OBJECT_TYPES
from bevmod_label.boxes import ObjectBox, fov_half_planes, grid_half_planes, overlaps
from bevmod_label.masks import bev_layers, clip_box_to_near_plane, footprint_cells, front_view_map

GRID = BEVGrid(x_min=-10, x_max=10, z_min=0, z_max=20, cell=0.25)
# A KITTI-like camera at 400x120 pixels.
P = np.array([[290.0, 0, 200, 0], [0, 290.0, 60, 0], [0, 0, 1, 0]])
SIZE = (400, 120)

# Box frame -> camera: box x (length) along camera x when yaw 0, box y along camera -z, box z up = camera -y.
R_CAM_BOX = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def box(x: float, z: float, yaw: float, lwh=(4.0, 1.8, 1.5), object_type="Car", track_id=0) -> ObjectBox:
    T_cam_box = make_transform(rot_y(yaw) @ R_CAM_BOX, [x, 1.65, z])
    return ObjectBox(track_id, object_type, lwh, T_cam_box, np.eye(4))


def cells_by_local_frame(b: ObjectBox, grid: BEVGrid) -> set[tuple[int, int]]:
    """Cells whose centre lies inside the box, tested in the box's own frame (an independent formula)."""
    x, z = grid.cell_centers()
    local = (np.stack([x.ravel(), np.full(x.size, 1.65), z.ravel()], axis=1) - b.T_cam_box[:3, 3]) @ b.T_cam_box[:3, :3]
    inside = (np.abs(local[:, 0]) <= b.size_lwh[0] / 2) & (np.abs(local[:, 1]) <= b.size_lwh[1] / 2)
    rows, cols = np.unravel_index(np.flatnonzero(inside), grid.shape)
    return set(zip(rows.tolist(), cols.tolist(), strict=True))


def test_footprint_cells_match_the_box_in_its_own_frame():
    for x, z, yaw in [(0.0, 10.0, 0.0), (3.1, 7.3, 0.6), (-4.2, 15.9, -1.2), (9.5, 12.0, 2.0)]:
        b = box(x, z, yaw)
        rows, cols = footprint_cells(b.footprint_xz, b.center_cam[[0, 2]], GRID)
        expected = cells_by_local_frame(b, GRID)
        assert set(zip(rows.tolist(), cols.tolist(), strict=True)) == expected | {_center_cell(b)}
        assert len(expected) > 50


def test_a_box_smaller_than_a_cell_still_marks_its_centre_cell():
    coarse = BEVGrid(x_min=-10, x_max=10, z_min=0, z_max=20, cell=1.0)
    b = box(0.3, 5.3, 0.0, lwh=(0.3, 0.3, 1.7), object_type="Pedestrian")
    rows, cols = footprint_cells(b.footprint_xz, b.center_cam[[0, 2]], coarse)
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == [(14, 10)]


def test_bev_layers_split_moving_static_and_carry_the_class():
    moving_van = box(-3.0, 8.0, 0.0, lwh=(5.0, 2.0, 2.0), object_type="Van")
    parked_car = box(4.0, 12.0, 0.3)
    layers = bev_layers([moving_van, parked_car], [True, False], GRID)
    assert layers["moving"].sum() == len(cells_by_local_frame(moving_van, GRID))
    assert layers["static"].sum() == len(cells_by_local_frame(parked_car, GRID))
    assert not (layers["moving"] & layers["static"]).any()
    assert set(np.unique(layers["class_id"][layers["moving"] > 0])) == {1 + OBJECT_TYPES.index("Van")}
    assert set(np.unique(layers["class_id"][layers["static"] > 0])) == {1 + OBJECT_TYPES.index("Car")}
    # Row 0 is the far edge: the parked car (z = 12) lies above the van (z = 8).
    assert np.flatnonzero(layers["static"].any(axis=1)).mean() < np.flatnonzero(layers["moving"].any(axis=1)).mean()


def test_field_of_view_counts_a_box_that_is_only_partly_inside():
    fov = fov_half_planes(P, SIZE[0], near_m=0.1)
    assert overlaps(box(0, 10, 0).footprint_xz, fov)
    assert not overlaps(box(-12, 5, 0).footprint_xz, fov)  # far out to the left
    assert not overlaps(box(0, -6, 0).footprint_xz, fov)  # behind the camera
    # The right edge of the view (column 399.5) at the box's far side, z = 10.9: 5 cm of it inside, or not.
    edge_x = (399.5 - 200) / 290.0 * 10.9
    assert overlaps(box(edge_x - 0.05 + 2.0, 10, 0).footprint_xz, fov)
    assert not overlaps(box(edge_x + 0.05 + 2.0, 10, 0).footprint_xz, fov)
    # A long truck crossing close in front: no corner projects into the image, yet it fills the view.
    truck = box(0.0, 3.0, 0.0, lwh=(16.0, 2.5, 3.5), object_type="Truck")
    h = truck.corners_cam @ P[:, :3].T
    u = h[:, 0] / h[:, 2]
    assert ((u < -0.5) | (u > SIZE[0] - 0.5)).all()
    assert overlaps(truck.footprint_xz, fov)


def test_range_is_overlap_with_the_grid():
    grid = grid_half_planes(GRID)
    assert overlaps(box(0, 19, 0).footprint_xz, grid)  # partly beyond z_max
    assert not overlaps(box(0, 22, 0).footprint_xz, grid)


def test_front_view_paints_the_nearer_box_over_the_farther_one():
    near_static = box(0.0, 8.0, 0.0)
    far_moving = box(0.5, 16.0, 0.0, lwh=(5.0, 2.0, 3.0))
    label = front_view_map([near_static, far_moving], [False, True], P, SIZE, near_m=0.1)
    u_near, v_near = _project(near_static.center_cam)
    assert label[v_near, u_near] == 2
    assert (label == 1).sum() > 0  # the far box shows above the near one
    # Painted in the other order, the far box does not cover the near one.
    swapped = front_view_map([far_moving, near_static], [True, False], P, SIZE, near_m=0.1)
    np.testing.assert_array_equal(label, swapped)


def test_box_hull_matches_the_projected_corners():
    b = box(0.0, 10.0, 0.4)
    label = front_view_map([b], [True], P, SIZE, near_m=0.1)
    h = b.corners_cam @ P[:, :3].T
    uv = h[:, :2] / h[:, 2:]
    assert label.sum() > 0
    ys, xs = np.nonzero(label)
    assert xs.min() >= np.floor(uv[:, 0].min()) and xs.max() <= np.ceil(uv[:, 0].max())
    assert ys.min() >= np.floor(uv[:, 1].min()) and ys.max() <= np.ceil(uv[:, 1].max())


def test_clip_to_near_plane_keeps_the_part_in_front():
    corners = box(0.0, 0.5, np.pi / 2).corners_cam  # length along z: from -1.5 to 2.5
    points = clip_box_to_near_plane(corners, 0.1)
    assert (points[:, 2] >= 0.1 - 1e-9).all()
    assert np.isclose(points[:, 2].min(), 0.1) and np.isclose(points[:, 2].max(), 2.5)


def _center_cell(b: ObjectBox) -> tuple[int, int]:
    col, row = GRID.to_pixel(b.center_cam[0], b.center_cam[2])
    return int(row), int(col)


def _project(point: np.ndarray) -> tuple[int, int]:
    h = P[:, :3] @ point + P[:, 3]
    return round(h[0] / h[2]), round(h[1] / h[2])
