"""LiDAR depth in the labels MCAP: round trip on synthetic drives whose geometry is known, drives without scans."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from bevmod_core.errors import InputError
from bevmod_core.geometry import rot_x, rot_y
from bevmod_core.kitti import find_drives
from bevmod_core.kitti.calib import KITTI_CAMERA_HEIGHT
from bevmod_core.kitti.oxts import FIELD_INDEX
from bevmod_core.labels import TOPIC_DEPTH, LabelsReader
from bevmod_label import LabelConfig, label_kitti
from bevmod_label.drive_parts import content_sha256
from bevmod_synth.calibration import IMU_HEIGHT_M

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def labelled_synth(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("depth") / "labels.mcap"
    label_kitti(synth_root, out)
    return out


def camera_points(labels: LabelsReader, drive: str, frame: int) -> np.ndarray:
    """The returns of a frame's depth map back-projected into camera 2: (N, 3) x right, y down, z forward."""
    P = labels.camera(drive).P
    depth = labels.depth(drive, frame)
    rows, cols = np.nonzero(depth)
    z = depth[rows, cols].astype(np.float64)
    w = z + P[2, 3]  # P = K [I | t]: its third row adds t_z to the depth
    x = (cols * w - P[0, 2] * z - P[0, 3]) / P[0, 0]
    y = (rows * w - P[1, 2] * z - P[1, 3]) / P[1, 1]
    return np.c_[x, y, z]


def test_every_frame_of_a_drive_with_scans_has_a_depth_map_at_the_image_size(labelled_synth, synth_root):
    with LabelsReader(labelled_synth) as labels:
        for drive in find_drives(synth_root):
            meta = labels.dataset["drives"][drive.name]
            assert meta["has_depth"] and meta["depth_frames"] == drive.num_frames == 12
            for frame in range(drive.num_frames):
                assert labels.has_depth(drive.name, frame)
                depth = labels.depth(drive.name, frame)
                assert depth.dtype == np.float32 and depth.shape == (94, 310)
                assert 1000 < (depth > 0).sum() < depth.size / 2  # sparse: an HDL-64 covers a few % of the pixels
                assert depth.max() < 121  # the synthetic scanner's range is 120 m


def test_road_returns_lie_on_the_road_and_none_below_it(labelled_synth, synth_root):
    """The synthetic road is the plane z = 0 under an IMU at IMU_HEIGHT_M tilted by the OXTS roll and pitch: returns
    back-projected from the stored depths lie on it to a few cm (range noise 2 cm), and none lies below it by more
    than half a pixel row (the depth of a pixel is stored at its centre), so the depths are the scene's."""
    drives = {d.name: d for d in find_drives(synth_root)}
    with LabelsReader(labelled_synth) as labels:
        for key in labels.frames:
            drive = drives[key.drive]
            packet = drive.oxts[key.frame]
            up_imu = (rot_y(packet[FIELD_INDEX["pitch"]]) @ rot_x(packet[FIELD_INDEX["roll"]])).T @ [0.0, 0.0, 1.0]
            T_cam_imu = drive.calibration.T_cam2_imu
            up_cam, imu_in_cam = T_cam_imu[:3, :3] @ up_imu, T_cam_imu[:3, 3]
            assert abs(IMU_HEIGHT_M - imu_in_cam @ up_cam - KITTI_CAMERA_HEIGHT) < 0.02  # the camera 1.65 m up
            points = camera_points(labels, key.drive, key.frame)
            height = (points - imu_in_cam) @ up_cam + IMU_HEIGHT_M  # above the road
            half_row_m = 0.5 * points[:, 2] / labels.camera(key.drive).P[1, 1]
            road = np.abs(height) < 0.05 + half_row_m
            assert road.sum() > 2000, key  # a road scene: a fifth to a half of some 11,000 returns are road
            near = road & (points[:, 2] < 30)  # where half a pixel row is under 8 cm
            assert np.sqrt(np.mean(height[near] ** 2)) < 0.04, key
            assert (height + half_row_m).min() > -0.05, key  # nothing below the road


def test_returns_on_objects_lie_inside_their_3d_boxes(labelled_synth):
    """Visible vehicles within 30 m get returns that back-project into their (exact) boxes, within 15 cm."""
    counts = []
    with LabelsReader(labelled_synth) as labels:
        for key in labels.frames:
            points = camera_points(labels, key.drive, key.frame)
            for obj in labels.record(key.drive, key.frame)["objects"]:
                if not obj["labelled"] or obj["occlusion"] != 0 or obj["distance_m"] > 30:
                    continue
                length, width, height = obj["size_lwh"]
                local = (points - obj["center_cam"]) @ rot_y(obj["yaw_cam"])  # into the box's own axes
                half = np.array([length, height, width]) / 2 + 0.15
                counts.append(int((np.abs(local) <= half).all(axis=1).sum()))
    assert len(counts) >= 20
    assert min(counts) >= 5 and np.median(counts) >= 200, counts  # hundreds of returns on a car 10-20 m away


def test_depth_messages_are_foxglove_raw_images_on_camera_time(labelled_synth):
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap.reader import make_reader

    with LabelsReader(labelled_synth) as labels, open(labelled_synth, "rb") as f:
        times = {(k.drive, k.timestamp_ns) for k in labels.frames}
        reader = make_reader(f)
        seen = 0
        for schema, channel, message in reader.iter_messages(topics=[TOPIC_DEPTH]):
            assert schema.name == "foxglove.RawImage"
            image = RawImage.FromString(message.data)
            assert image.encoding == "16UC1" and image.frame_id == "camera_02"
            assert (channel.metadata["drive"], message.log_time) in times
            assert image.timestamp.ToNanoseconds() == message.log_time
            seen += 1
        assert seen == 24


def test_a_drive_without_scans_is_labelled_without_depth(labelled_sample):
    """The real sample has no velodyne_points/data: every frame is labelled, none has depth, and it says so."""
    with LabelsReader(labelled_sample) as labels:
        assert labels.dataset["drives"][DRIVE]["has_depth"] is False
        assert labels.dataset["drives"][DRIVE]["depth_frames"] == 0
        assert not any(labels.has_depth(k.drive, k.frame) for k in labels.frames)
        with pytest.raises(InputError, match="has no depth"):
            labels.depth(DRIVE, 0)


def test_the_summary_names_the_drives_without_depth(sample_copy, tmp_path):
    summary = label_kitti(sample_copy, tmp_path / "x.mcap")
    assert summary.without_depth == [DRIVE]


def test_depth_off_writes_no_depth_topic(synth_root, tmp_path):
    out = tmp_path / "x.mcap"
    summary = label_kitti(synth_root, out, LabelConfig(depth=False), pattern=DRIVE)
    assert summary.drives[0].depth_frames == 0
    with LabelsReader(out) as labels:
        assert not labels.has_depth(DRIVE, 0) and labels.dataset["label_config"]["depth"] is False


def test_the_content_hash_holds_the_scans_when_depth_is_on(synth_root, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(synth_root, root)
    drive = find_drives(root)[0]
    with_scans, without = content_sha256(drive, depth=True), content_sha256(drive, depth=False)
    scan = drive.velodyne_path(3)
    scan.write_bytes(scan.read_bytes() + np.array([5.0, 0.0, 0.0, 0.1], dtype="<f4").tobytes())
    assert content_sha256(drive, depth=True) != with_scans
    assert content_sha256(drive, depth=False) == without
