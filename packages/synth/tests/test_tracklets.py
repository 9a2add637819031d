"""Tracklets against the ground truth: world motion, moving flags, KITTI's fields, the annotation noise."""

from __future__ import annotations

import json

import numpy as np

from bevmod_core.kitti import Occlusion, PoseState, Truncation, find_drives


def _truth(drive) -> dict:
    return json.loads((drive.path / "ground_truth.json").read_text())


def _world_centres(drive, tracklet) -> np.ndarray:
    """Tracklet origins in the world frame: T_world_imu · T_imu_velo · p_velo."""
    T_imu_velo = drive.calibration.T_imu_velo
    p = np.c_[tracklet.poses[:, :3], np.ones(tracklet.num_frames)]
    return np.stack([(drive.T_world_imu[f] @ T_imu_velo @ q)[:3] for f, q in zip(tracklet.frames, p, strict=True)])


def test_tracklets_match_the_sidecar_objects(exact_root):
    for drive in find_drives(exact_root):
        objects = _truth(drive)["objects"]
        for tracklet, obj in zip(drive.tracklets, objects, strict=True):
            assert obj["track_id"] == tracklet.track_id
            assert obj["class"] == tracklet.object_type
            assert obj["first_frame"] == tracklet.first_frame
            assert len(obj["moving"]) == len(obj["speed_mps"]) == tracklet.num_frames == obj["num_frames"]
            l, w, h = obj["size_lwh"]
            np.testing.assert_allclose(tracklet.size_hwl, (h, w, l), rtol=1e-6)


def test_world_motion_of_the_tracklets_matches_the_moving_flags(exact_root):
    """Without noise, a standing object stays put in the world to numerical precision and a moving one moves."""
    checked = {"static": 0, "moving": 0}
    for drive in find_drives(exact_root):
        for tracklet, obj in zip(drive.tracklets, _truth(drive)["objects"], strict=True):
            centres = _world_centres(drive, tracklet)
            np.testing.assert_allclose(centres, obj["center_world"], atol=1e-6)
            step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
            moving, speed = np.array(obj["moving"]), np.array(obj["speed_mps"])
            still = ~moving[1:] & ~moving[:-1]
            assert np.all(step[still] < 1e-6), (tracklet.track_id, step[still])
            fast = (speed[1:] > 0.5) & (speed[:-1] > 0.5)
            assert np.all(step[fast] > 0.04), (tracklet.track_id, step[fast])
            checked["static"] += int(still.sum())
            checked["moving"] += int(fast.sum())
    assert checked["static"] > 0 and checked["moving"] > 0


def test_kitti_fields(exact_root):
    for drive in find_drives(exact_root):
        for t in drive.tracklets:
            assert set(t.states) <= {PoseState.LABELED, PoseState.INTERPOLATED}
            assert t.states[0] == t.states[-1] == PoseState.LABELED, "tracks start and end on a keyframe"
            assert set(t.occlusion) <= {Occlusion.VISIBLE, Occlusion.PARTLY, Occlusion.FULLY}
            assert set(t.truncation) <= set(Truncation) - {Truncation.UNSET}
            assert np.all(t.poses[:, 3:5] == 0), "KITTI keeps only the yaw"
            assert np.all((t.amt_occlusion >= 0) & (t.amt_occlusion <= 1))
            # bottom-face centre on the road, 1.73 m below the Velodyne, whose axis leans about 0.85 degrees
            distance = np.hypot(t.poses[:, 0], t.poses[:, 1])
            assert np.all(np.abs(t.poses[:, 2] + 1.73) < 0.05 + 0.02 * distance)
            assert np.all(np.hypot(t.poses[:, 0], t.poses[:, 1]) < 90)


def test_annotation_noise_is_kitti_like(noisy_root, exact_root):
    """Positions off by centimetres (more for far objects), yaw by a degree or two; sizes by a few percent."""
    drive = find_drives(noisy_root)[0]
    errors, yaw_errors, far, near = [], [], [], []
    for tracklet, obj in zip(drive.tracklets, _truth(drive)["objects"], strict=True):
        err = np.linalg.norm(_world_centres(drive, tracklet) - np.array(obj["center_world"]), axis=1)
        errors.append(err)
        distance = np.hypot(tracklet.poses[:, 0], tracklet.poses[:, 1])
        far += list(err[distance > 35])
        near += list(err[distance < 15])
        world_yaw = np.array(obj["yaw_world"])
        ego_yaw = np.arctan2(drive.T_world_imu[tracklet.frames, 1, 0], drive.T_world_imu[tracklet.frames, 0, 0])
        velo_yaw = tracklet.poses[:, 5] + ego_yaw  # the Velodyne's yaw on the IMU is below 0.1 degrees
        yaw_errors.append(np.angle(np.exp(1j * (velo_yaw - world_yaw))))
    e = np.concatenate(errors)
    assert 0.01 < np.median(e) < 0.15 and e.max() < 0.8
    if far and near:
        assert np.mean(far) > np.mean(near)
    yaw = np.degrees(np.abs(np.concatenate(yaw_errors)))
    assert 0.2 < np.median(yaw) < 4 and yaw.max() < 12
    # the exact drives have the same scenes, without noise
    assert len(find_drives(exact_root)[0].tracklets) > 0
