"""Moving objects from BEV masks, on hand-made masks with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.geometry import make_transform, rot_y
from bevmod_core.grid import BEVGrid
from bevmod_pipeline.objects import ObjectTracker, extract_objects

GRID = BEVGrid(cell=0.25)


def box_mask(x: float, z: float, length: float, width: float, heading: float) -> np.ndarray:
    """A BEV probability map with one rectangle (the cells whose centre it holds); ``heading`` turns the long
    side from forward (z) towards x."""
    cx, cz = GRID.cell_centers()
    along = (cx - x) * np.sin(heading) + (cz - z) * np.cos(heading)
    across = (cx - x) * np.cos(heading) - (cz - z) * np.sin(heading)
    return ((np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)).astype(np.float32)


@pytest.mark.parametrize("heading", [0.0, 0.4, -0.7, 1.2])
def test_one_car_is_found_where_it_is(heading):
    prob = box_mask(3.0, 20.0, 4.5, 1.8, heading)
    (car,) = extract_objects(prob, GRID)
    assert (car.x_m, car.z_m) == pytest.approx((3.0, 20.0), abs=0.15)
    assert car.length_m == pytest.approx(4.5, abs=0.4)
    assert car.width_m == pytest.approx(1.8, abs=0.4)
    assert car.heading_rad == pytest.approx(heading, abs=0.1)
    assert car.area_m2 == pytest.approx(4.5 * 1.8, rel=0.15)
    assert car.score == 1.0 and car.track_id == -1 and car.velocity_mps is None


def test_regions_are_apart_small_ones_dropped_and_nearest_first():
    prob = box_mask(-5.0, 30.0, 4.0, 2.0, 0.0) + box_mask(4.0, 12.0, 4.0, 2.0, 0.0)
    prob[5, 5] = 1.0  # one cell: 0.0625 m2, below the 1 m2 minimum
    found = extract_objects(prob, GRID)
    assert [(round(o.x_m), round(o.z_m)) for o in found] == [(4, 12), (-5, 30)]
    assert extract_objects(prob * 0.4, GRID) == []  # below the threshold


def test_velocity_without_poses_is_relative_to_the_camera():
    tracker = ObjectTracker()
    first = tracker.update(extract_objects(box_mask(0.0, 20.0, 4.0, 2.0, 0.0), GRID), 0, None)
    second = tracker.update(extract_objects(box_mask(0.0, 21.0, 4.0, 2.0, 0.0), GRID), 100_000_000, None)
    assert first[0].velocity_mps is None
    assert second[0].track_id == first[0].track_id
    assert second[0].velocity_mps == pytest.approx((0.0, 10.0), abs=0.5)  # 1 m in 0.1 s, away from the camera


def test_ego_motion_is_removed_with_poses():
    """The ego drives forward 1 m per frame behind a car doing the same: the car seen still, its velocity 10 m/s."""
    tracker = ObjectTracker()
    mask = box_mask(0.0, 15.0, 4.0, 2.0, 0.0)
    for step in range(3):
        T_world_camera = make_transform(np.eye(3), [0.0, 0.0, float(step)])
        (car,) = tracker.update(extract_objects(mask, GRID), step * 100_000_000, T_world_camera)
    assert car.track_id == 0
    assert car.velocity_mps == pytest.approx((0.0, 10.0), abs=0.5)


def test_velocity_is_in_the_current_camera_frame():
    """A camera turned 90 degrees sees a world-forward motion as a sideways one."""
    tracker = ObjectTracker()
    T_world_camera = make_transform(rot_y(np.pi / 2), [0.0, 0.0, 0.0])
    for step, z in enumerate((15.0, 16.0)):
        (car,) = tracker.update(extract_objects(box_mask(0.0, z, 4.0, 2.0, 0.0), GRID), step * 100_000_000,
                                T_world_camera)  # fmt: skip
    assert car.velocity_mps == pytest.approx((0.0, 10.0), abs=0.5)


def test_tracks_do_not_jump_between_far_objects():
    tracker = ObjectTracker(gate_m=3.0)
    (a,) = tracker.update(extract_objects(box_mask(-8.0, 20.0, 4.0, 2.0, 0.0), GRID), 0, None)
    (b,) = tracker.update(extract_objects(box_mask(8.0, 20.0, 4.0, 2.0, 0.0), GRID), 100_000_000, None)
    assert a.track_id != b.track_id and b.velocity_mps is None
