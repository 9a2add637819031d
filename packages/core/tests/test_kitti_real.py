"""The readers against the real KITTI raw sample and against pykitti, the reference implementation."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.geometry import invert
from bevmod_core.kitti import OXTS_FIELDS, Occlusion, PoseState, Truncation, find_drives

pykitti = pytest.importorskip("pykitti")


@pytest.fixture(scope="module")
def drive(kitti_sample):
    return find_drives(kitti_sample)[0]


@pytest.fixture(scope="module")
def reference(kitti_sample):
    return pykitti.raw(str(kitti_sample), "2011_09_26", "0001")


def test_finds_the_one_drive(kitti_sample):
    drives = find_drives(kitti_sample)
    assert [d.name for d in drives] == ["2011_09_26_drive_0001_sync"]
    assert find_drives(kitti_sample, "*_0001_*")[0].name == drives[0].name


def test_calibration_matches_pykitti(drive, reference):
    calib, ref = drive.calibration, reference.calib
    np.testing.assert_allclose(calib.T_cam2_velo, ref.T_cam2_velo, atol=1e-12)
    np.testing.assert_allclose(calib.T_cam2_imu, ref.T_cam2_imu, atol=1e-12)
    np.testing.assert_allclose(calib.T_velo_imu, ref.T_velo_imu, atol=1e-12)
    np.testing.assert_allclose(calib.P_rect[2], ref.P_rect_20, atol=1e-12)
    np.testing.assert_allclose(calib.R_rect[0], ref.R_rect_00[:3, :3], atol=1e-12)
    np.testing.assert_allclose(calib.K_cam2(), ref.K_cam2, atol=1e-12)
    assert calib.image_size(2) == (1242, 375)
    assert calib.D[2].shape == (5,) and calib.S[2].tolist() == [1392.0, 512.0]


def test_P_cam2_projects_like_the_devkit(drive, reference):
    """A Velodyne point projected our way (camera-2 frame, P_cam2) lands where the devkit puts it."""
    calib = drive.calibration
    p_velo = np.array([[12.0, 3.0, -1.0], [30.0, -5.0, 0.5], [7.0, 0.2, -1.6]])
    h = np.c_[p_velo, np.ones(3)]
    # devkit: P_rect_02 @ R_rect_00 @ T_cam0_velo, rectified camera-0 coordinates
    R0 = np.eye(4)
    R0[:3, :3] = calib.R_rect[0]
    devkit = (calib.P_rect[2] @ R0 @ calib.T_cam0_velo @ h.T).T
    devkit_uv = devkit[:, :2] / devkit[:, 2:]
    ours = (calib.P_cam2() @ calib.T_cam2_velo @ h.T).T
    np.testing.assert_allclose(ours[:, :2] / ours[:, 2:], devkit_uv, atol=1e-9)


def test_intrinsics_scale_to_the_stored_images(drive):
    size = drive.image_size(2)
    assert size == (497, 150)
    K_full, K_small = drive.calibration.K_cam2(), drive.calibration.K_cam2(size)
    assert K_small[0, 0] == pytest.approx(K_full[0, 0] * 497 / 1242)
    assert K_small[1, 1] == pytest.approx(K_full[1, 1] * 150 / 375)
    # the principal point keeps its place relative to the image
    assert (K_small[0, 2] + 0.5) / 497 == pytest.approx((K_full[0, 2] + 0.5) / 1242)


def test_ego_motion_matches_pykitti(drive, reference):
    poses = drive.T_world_imu
    assert poses.shape == (108, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    ref = [p.T_w_imu for p in reference.oxts]
    for i in range(1, 108):
        np.testing.assert_allclose(
            invert(poses[i - 1]) @ poses[i], invert(ref[i - 1]) @ ref[i], atol=1e-8
        )  # nm: float64 at Mercator magnitudes
    np.testing.assert_allclose(poses[-1], invert(ref[0]) @ ref[-1], atol=1e-6)


def test_oxts_fields_by_name(drive, reference):
    assert len(OXTS_FIELDS) == 30
    packet = reference.oxts[10].packet
    for name in ("lat", "lon", "yaw", "vf", "numsats", "orimode"):
        assert drive.oxts[10, OXTS_FIELDS.index(name)] == pytest.approx(getattr(packet, name))


def test_timestamps(drive, reference):
    stamps = drive.oxts_timestamps_ns
    assert len(stamps) == 108 and np.all(np.diff(stamps) > 0)
    assert stamps[0] == pytest.approx(reference.timestamps[0].timestamp() * 1e9, abs=1e3)
    frame = drive.frame_timestamps_ns()
    np.testing.assert_array_equal(frame[:6], drive.image_timestamps_ns(2))  # camera time where it exists
    assert np.all(np.diff(frame) > 0)


def test_tracklets_of_the_real_drive(drive):
    tracks = drive.tracklets
    assert len(tracks) == 15
    types = [t.object_type for t in tracks]
    assert types.count("Car") == 12 and types.count("Tram") == 1 and types.count("Cyclist") == 2
    first = tracks[0]
    assert first.track_id == 0 and first.first_frame == 0 and first.num_frames == 14
    assert first.size_hwl == pytest.approx((2.1672349, 1.7057118, 4.3293562))
    assert first.poses[0] == pytest.approx(
        [25.212516037456261, 8.6033915444744817, -1.7921571450416216, 0, 0, -3.1842001424562025]
    )
    assert first.states[:2] == (PoseState.LABELED, PoseState.INTERPOLATED)
    assert first.occlusion[0] is Occlusion.VISIBLE and first.truncation[0] is Truncation.IN_IMAGE
    assert all(t.first_frame >= 0 and t.last_frame < 108 for t in tracks)


def test_images(drive):
    assert drive.image_frames(2) == [0, 1, 2, 3, 4, 5]
    image = drive.image(3)
    assert image.shape == (150, 497, 3) and image.dtype == np.uint8
    assert drive.image(3, camera=0).shape == (150, 497)
