"""Sparse LiDAR depth: hand-made points with known pixels and depths, the real KITTI calibration, the 16-bit encoding."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.depth import (
    decode_depth,
    depth_from_message,
    depth_message,
    encode_depth,
    project_points,
    sparse_depth,
)
from bevmod_core.kitti import find_drives

# A camera with f = 10 px and principal point (4, 3) in a 10x8 image; the Velodyne frame is the camera frame.
P = np.array([[10.0, 0.0, 4.0, 0.0], [0.0, 10.0, 3.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
SIZE = (10, 8)
IDENTITY = np.eye(4)


def depth_of(points: list[tuple[float, float, float]], T: np.ndarray = IDENTITY) -> np.ndarray:
    scan = np.array([(*p, 0.5) for p in points], dtype=np.float32)  # reflectance is carried and ignored
    return sparse_depth(scan, T, P, SIZE)


def test_a_point_lands_on_its_pixel_with_its_depth():
    depth = depth_of([(0.0, 0.0, 5.0), (0.5, -0.5, 5.0)])  # (u, v) = (4, 3) and (5, 2)
    assert depth.dtype == np.float32 and depth.shape == (8, 10)
    assert depth[3, 4] == 5.0 and depth[2, 5] == 5.0
    assert (depth > 0).sum() == 2


def test_pixel_centres_are_integer_coordinates():
    """A point at u = 6.5 belongs to pixel 7, at 6.49 to pixel 6; u = -0.4 is still pixel 0, u = -0.6 is outside."""
    z = 10.0
    for u, column in [(6.5, 7), (6.49, 6), (-0.4, 0), (9.49, 9)]:
        depth = depth_of([((u - 4.0) * z / 10.0, 0.0, z)])
        assert np.flatnonzero(depth[3]).tolist() == [column], u
    for u in (-0.6, 9.5, 30.0):
        assert not depth_of([((u - 4.0) * z / 10.0, 0.0, z)]).any(), u
    for v in (-0.6, 7.5):  # above and below the image
        assert not depth_of([(0.0, (v - 3.0) * z / 10.0, z)]).any(), v


def test_points_behind_or_at_the_camera_are_dropped():
    # Each would project onto an empty pixel of its own (or onto (4, 3), the first point's) if it were kept.
    depth = depth_of(
        [
            (0.0, 0.0, 5.0),  # kept: (4, 3)
            (0.0, 0.0, -5.0),  # behind: would land on (4, 3) too
            (0.005, 0.005, 0.05),  # inside the near plane (z <= 0.1 m): would be (5, 4)
            (-0.3, 0.3, -2.0),  # behind: would be (5.5, 1.5) -> (6, 2)
            (0.0, 0.0, 0.0),  # at the camera's centre: no pixel at all
        ]
    )
    assert depth[3, 4] == 5.0 and (depth > 0).sum() == 1
    exactly_at_the_plane = np.array([[0.01, 0.01, 0.1]])  # float64: z is exactly 0.1, dropped; just beyond, kept
    assert not sparse_depth(exactly_at_the_plane, IDENTITY, P, SIZE).any()
    assert sparse_depth(exactly_at_the_plane * 1.001, IDENTITY, P, SIZE)[4, 5] == np.float32(0.1001)


def test_the_nearest_return_wins_a_pixel_in_any_order():
    far, near = (0.2 * 6, 0.3 * 6, 6.0), (0.2 * 3, 0.3 * 3, 3.0)  # both at (u, v) = (6, 6)
    for points in ([far, near], [near, far], [far, near, far]):
        depth = depth_of(points)
        assert depth[6, 6] == 3.0 and (depth > 0).sum() == 1


def test_nan_and_inf_points_are_dropped():
    depth = depth_of([(0.0, 0.0, 5.0), (np.nan, 0.0, 5.0), (0.0, 0.0, np.inf), (np.inf, 0.0, 5.0)])
    assert depth[3, 4] == 5.0 and (depth > 0).sum() == 1


def test_an_empty_scan_gives_an_empty_map():
    assert not sparse_depth(np.zeros((0, 4), np.float32), IDENTITY, P, SIZE).any()


def test_the_transform_is_applied_before_projecting():
    """Velodyne x forward, y left, z up; the camera x right, y down, z forward, 1.65 m above the road."""
    T_cam_velo = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])
    depth = depth_of([(20.0, 0.0, -1.65)], T_cam_velo)  # a road point 20 m ahead
    v = 3.0 + 10.0 * 1.65 / 20.0  # 3.825 -> row 4
    assert depth[int(np.floor(v + 0.5)), 4] == 20.0


@pytest.fixture(scope="module")
def calibration(kitti_sample):
    return find_drives(kitti_sample)[0].calibration


def test_on_the_real_calibration_points_land_where_P_cam2_T_cam2_velo_puts_them(calibration):
    """Our projection agrees with core's P_cam2 @ T_cam2_velo to 1e-9 px, and each depth lands in that pixel."""
    rng = np.random.default_rng(0)
    n = 2000
    scan = np.c_[rng.uniform(2, 60, n), rng.uniform(-20, 20, n), rng.uniform(-2, 1, n), rng.uniform(0, 1, n)]
    size = (1242, 375)
    P_full = calibration.P_cam2(size)
    T = calibration.T_cam2_velo
    uv, z = project_points(scan, T, P_full)
    h = np.c_[scan[:, :3], np.ones(n)]
    expected = (P_full @ T @ h.T).T
    np.testing.assert_allclose(uv, expected[:, :2] / expected[:, 2:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(z, (T @ h.T).T[:, 2], rtol=0, atol=1e-12)

    depth = sparse_depth(scan.astype(np.float32), T, P_full, size)
    uv32, z32 = project_points(scan.astype(np.float32), T, P_full)  # what the float32 scan really holds
    col, row = np.floor(uv32[:, 0] + 0.5).astype(int), np.floor(uv32[:, 1] + 0.5).astype(int)
    inside = (z32 > 0.1) & (col >= 0) & (col < size[0]) & (row >= 0) & (row < size[1])
    assert inside.sum() > 300
    for r, c in zip(row[inside], col[inside], strict=True):
        assert depth[r, c] == np.float32(z32[inside][(row[inside] == r) & (col[inside] == c)].min())
    assert (depth > 0).sum() == len(set(zip(row[inside], col[inside], strict=True)))


def test_the_projection_scales_to_the_stored_image_size(calibration):
    """At 497x150 (the sample's images) a point lands where the full-size pixel lands, scaled: u' = (u + 0.5) s - 0.5."""
    scan = np.array([[15.0, 2.0, -1.0, 0.0]])
    T = calibration.T_cam2_velo
    uv_full, _ = project_points(scan, T, calibration.P_cam2((1242, 375)))
    uv_small, _ = project_points(scan, T, calibration.P_cam2((497, 150)))
    s = np.array([497 / 1242, 150 / 375])
    np.testing.assert_allclose(uv_small[0], (uv_full[0] + 0.5) * s - 0.5, atol=1e-9)


def test_the_encoding_is_kittis_depth_completion_convention():
    depth = np.array([[0.0, 1.0, 10.123], [255.99, 300.0, 0.1]], dtype=np.float32)
    stored = encode_depth(depth)
    assert stored.dtype == np.uint16
    assert stored.tolist() == [[0, 256, round(10.123 * 256)], [round(255.99 * 256), 65535, round(0.1 * 256)]]
    back = decode_depth(stored)
    assert back.dtype == np.float32 and back[0, 0] == 0 and back[0, 1] == 1.0
    assert np.abs(back[0, 2] - 10.123) <= 1 / 512 and back[1, 1] == pytest.approx(65535 / 256)


def test_the_message_is_a_16UC1_raw_image_that_reads_back():
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    depth = np.zeros((8, 10), dtype=np.float32)
    depth[3, 4], depth[7, 9] = 5.0, 87.3
    data = depth_message(1_317_000_000_123_456_789, "camera_02", depth)
    message = RawImage.FromString(data)
    assert (message.encoding, message.width, message.height, message.step) == ("16UC1", 10, 8, 20)
    assert message.frame_id == "camera_02" and message.timestamp.ToNanoseconds() == 1_317_000_000_123_456_789
    assert int.from_bytes(message.data[2 * (3 * 10 + 4) :][:2], "little") == 5 * 256  # little-endian, row-major
    np.testing.assert_array_equal(depth_from_message(data), decode_depth(encode_depth(depth)))
