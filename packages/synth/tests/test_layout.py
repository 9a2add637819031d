"""The written drives are KITTI raw: the devkit's layout, readable by bevmod's readers and by pykitti."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from bevmod_core.geometry import make_transform, rot_x, rot_y, transform_points
from bevmod_core.kitti import find_drives, read_calibration
from bevmod_synth.calibration import IMU_HEIGHT_M, calibration_texts

pykitti = pytest.importorskip("pykitti")


def _truth(drive) -> dict:
    return json.loads((drive.path / "ground_truth.json").read_text())


def test_every_file_of_the_layout(exact_root, exact_config):
    drives = find_drives(exact_root)
    assert [d.name for d in drives] == ["2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"]
    date = exact_root / "2011_09_26"
    assert sorted(p.name for p in date.glob("calib_*.txt")) == [
        "calib_cam_to_cam.txt",
        "calib_imu_to_velo.txt",
        "calib_velo_to_cam.txt",
    ]
    assert not list(date.glob(".*")), "no partial drive folder is left behind"
    n = exact_config.frames
    for drive in drives:
        p = drive.path
        for sensor in ("image_02", "oxts", "velodyne_points"):
            assert len((p / sensor / "timestamps.txt").read_text().splitlines()) == n
        assert len(list((p / "image_02" / "data").glob("*.png"))) == n
        assert len(list((p / "oxts" / "data").glob("*.txt"))) == n
        assert len(list((p / "velodyne_points" / "data").glob("*.bin"))) == n
        assert (p / "oxts" / "dataformat.txt").read_text().startswith("lat:")
        assert (p / "velodyne_points" / "timestamps_start.txt").is_file()
        assert (p / "tracklet_labels.xml").is_file() and (p / "ground_truth.json").is_file()
        assert len(list((p / "flow").glob("*.flo"))) == n - 1
        assert drive.sensors() == ["image_02", "oxts", "velodyne_points"]


def test_calibration_is_kittis_2011_09_26(exact_root, kitti_sample):
    for name in calibration_texts():
        assert (exact_root / "2011_09_26" / name).read_text() == (kitti_sample / "2011_09_26" / name).read_text()
    ours, real = read_calibration(exact_root / "2011_09_26"), read_calibration(kitti_sample / "2011_09_26")
    np.testing.assert_array_equal(ours.T_cam2_velo, real.T_cam2_velo)
    np.testing.assert_array_equal(ours.T_velo_imu, real.T_velo_imu)


def test_readers_load_everything(exact_root, exact_config):
    for drive in find_drives(exact_root):
        truth = _truth(drive)
        assert drive.num_frames == exact_config.frames == truth["frames"]
        assert drive.image_size(2) == exact_config.image_size
        assert drive.image(0).shape == (94, 310, 3) and drive.image(0).dtype == np.uint8
        assert drive.calibration.image_size(2) == (1242, 375), "the calibration stays the full-size one"
        scan = drive.velodyne(3)
        assert scan.dtype == np.float32 and scan.shape[1] == 4 and len(scan) > 50_000
        assert scan[:, 3].min() >= 0 and scan[:, 3].max() < 1
        assert np.array_equal(drive.frame_timestamps_ns(), np.array(truth["timestamps_ns"]))
        assert len(drive.tracklets) == len(truth["objects"]) > 0


def test_velodyne_sees_the_road_where_the_poses_put_it(exact_root):
    """In the level frame of the IMU (OXTS roll and pitch undone) the road is 0.93 m below it, flat."""
    drive = find_drives(exact_root)[0]
    for frame in (0, 7):
        scan = drive.velodyne(frame)
        roll, pitch = drive.oxts[frame, 3:5]
        T_level_imu = make_transform(rot_y(pitch) @ rot_x(roll), np.zeros(3))
        points = transform_points(T_level_imu @ drive.calibration.T_imu_velo, scan[:, :3])
        near = np.hypot(points[:, 0], points[:, 1]) < 15
        on_road = np.abs(points[near, 2] + IMU_HEIGHT_M) < 0.06  # 2 cm of range noise
        assert on_road.mean() > 0.5
    elevation = np.degrees(np.arctan2(scan[:, 2], np.hypot(scan[:, 0], scan[:, 1])))
    assert elevation.min() > -25.0 and elevation.max() < 2.5


def test_ego_motion_from_the_oxts_matches_the_ground_truth(exact_root):
    for drive in find_drives(exact_root):
        truth = np.array(_truth(drive)["ego_poses"]).reshape(-1, 4, 4)
        np.testing.assert_allclose(drive.T_world_imu, truth, rtol=0, atol=1e-6)
        assert np.linalg.norm(truth[-1, :3, 3]) > 0.5 or _truth(drive)["ego_speed_mps"][-1] == 0


def test_pykitti_reads_the_drives_and_agrees(exact_root, exact_config):
    for drive in find_drives(exact_root):
        raw = pykitti.raw(str(exact_root), drive.id.date, drive.id.number)
        truth = np.array(_truth(drive)["ego_poses"]).reshape(-1, 4, 4)
        T = np.array([packet.T_w_imu for packet in raw.oxts])
        relative = np.einsum("ij,njk->nik", np.linalg.inv(T[0]), T)
        np.testing.assert_allclose(relative, truth, rtol=0, atol=1e-6)
        assert raw.get_cam2(0).size == exact_config.image_size
        assert raw.get_velo(0).shape[1] == 4
        np.testing.assert_allclose(raw.calib.T_cam2_velo, drive.calibration.T_cam2_velo, atol=1e-12)
        assert len(raw.timestamps) == exact_config.frames


def test_oxts_velocities_and_attitude_follow_the_motion(exact_root):
    drive = find_drives(exact_root)[0]
    truth = _truth(drive)
    packets = drive.oxts
    col = {name: i for i, name in enumerate(("lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl"))}
    np.testing.assert_allclose(packets[:, col["vf"]], truth["ego_speed_mps"], atol=0.02)
    assert np.all(np.abs(packets[:, col["vl"]]) < 0.3)
    # displacement over a frame = velocity x time, in the north/east axes
    dt = np.diff(drive.oxts_timestamps_ns) / 1e9
    poses = drive.T_world_imu
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    speed = np.hypot(packets[:, col["vn"]], packets[:, col["ve"]])
    np.testing.assert_allclose(step, 0.5 * (speed[1:] + speed[:-1]) * dt, atol=0.03)
    assert np.all(np.abs(packets[:, [col["roll"], col["pitch"]]]) < np.deg2rad(2))
    assert np.all(np.abs(packets[:, 13] - 9.81) < 0.5), "az holds gravity"


def test_images_look_like_a_street(exact_root):
    drive = find_drives(exact_root)[0]
    image = drive.image(0)
    assert image.std() > 20, "not a flat image"
    top, bottom = image[:10].mean(axis=(0, 1)), image[-10:].mean(axis=(0, 1))
    assert not np.allclose(top, bottom, atol=10), "sky above differs from road below"
    png = cv2.imread(str(drive.image_path(0)), cv2.IMREAD_UNCHANGED)
    assert png.shape == (94, 310, 3)


def test_a_velodyne_turn_cut_to_the_camera_gives_its_depth_image_as_the_full_turn(
    exact_root, exact_config, monkeypatch
):
    """The chain's drives record CAMERA_VELODYNE_FOV of the turn: every return camera 2 sees, none it does not.

    Without dropout and noise (their draws depend on how many rays there are) the two scans project to the same
    sparse depth image, and the cut one holds only returns ahead."""
    from bevmod_core.depth import sparse_depth
    from bevmod_synth import velodyne as velodyne_module
    from bevmod_synth.config import CAMERA_VELODYNE_FOV
    from bevmod_synth.scene import build_scene

    monkeypatch.setattr(velodyne_module, "DROPOUT", 0.0)
    monkeypatch.setattr(velodyne_module, "RANGE_NOISE_M", 0.0)
    drive = find_drives(exact_root)[0]
    calib = drive.calibration
    scene = build_scene(exact_config.seed, 1, exact_config.frames)  # the drive the sensors of `drive` saw
    full = velodyne_module.Velodyne(calib.T_imu_velo)
    cut = velodyne_module.Velodyne(calib.T_imu_velo, fov_deg=CAMERA_VELODYNE_FOV)
    size = (1242, 375)
    P = calib.P_cam2(size)
    for frame in (0, 11):
        prims = scene.prims_at(frame)
        scans = [v.scan(scene.T_map_imu[frame], prims, scene.ground, scene.texture_seed, (exact_config.seed, 1, frame))
                 for v in (full, cut)]  # fmt: skip
        assert len(scans[1]) < 0.4 * len(scans[0])
        azimuth = np.degrees(np.arctan2(scans[1][:, 1], scans[1][:, 0]))
        assert np.abs(azimuth).max() <= CAMERA_VELODYNE_FOV / 2 + 0.1
        depths = [sparse_depth(scan, calib.T_cam2_velo, P, size) for scan in scans]
        assert (depths[0] > 0).sum() > 10_000
        np.testing.assert_allclose(depths[1], depths[0], rtol=0, atol=1e-5)
