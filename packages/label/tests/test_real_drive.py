"""The real KITTI drive: all 108 frames labelled, every object's decision printed and checked against its trajectory."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_core.geometry import invert
from bevmod_core.kitti import find_drives
from bevmod_core.labels import (
    FRAME_LABELS_SCHEMA,
    TOPIC_BEV,
    TOPIC_CALIBRATION,
    TOPIC_FRONT_VIEW,
    TOPIC_IMAGE,
    TOPIC_OBJECTS,
    TOPIC_RECORDS,
    TOPIC_TF,
    LabelsReader,
)
from bevmod_label.motion import world_positions

DRIVE = "2011_09_26_drive_0001_sync"
DATA_CARDS = Path(__file__).resolve().parents[3] / "data_cards"


def test_every_frame_is_labelled_with_its_camera_time(labelled_sample, kitti_sample):
    drive = find_drives(kitti_sample)[0]
    with LabelsReader(labelled_sample) as labels:
        assert [(k.drive, k.frame) for k in labels.frames] == [(DRIVE, i) for i in range(108)]
        assert [k.frame for k in labels.frames if k.has_image] == [0, 1, 2, 3, 4, 5]
        assert [k.timestamp_ns for k in labels.frames] == drive.frame_timestamps_ns().tolist()
        for key in labels.frames:
            record = labels.record(key.drive, key.frame)
            assert (record["frame"], record["timestamp_ns"], record["has_image"]) == (
                key.frame,
                key.timestamp_ns,
                key.has_image,
            )
        image = labels.image(DRIVE, 0)
        np.testing.assert_array_equal(image, drive.image(0))  # the original PNG, bit for bit
        camera = labels.camera(DRIVE)
        assert (camera.width, camera.height) == (497, 150)
        np.testing.assert_allclose(camera.P, drive.calibration.P_cam2((497, 150)))
        assert labels.front_view(DRIVE, 50).shape == (150, 497)  # frames without an image still have a map
        assert labels.bev(DRIVE, 50).moving.shape == labels.grid.shape


def test_every_decision_matches_the_drive_trajectories(labelled_sample, kitti_sample):
    """Prints each object's decision beside its world-frame motion; parked cars static, tram and cyclists moving."""
    drive = find_drives(kitti_sample)[0]
    with LabelsReader(labelled_sample) as labels:
        states: dict[int, list[bool]] = {}
        for key in labels.frames:
            for obj in labels.record(key.drive, key.frame)["objects"]:
                states.setdefault(obj["track_id"], []).append(obj["moving"])
    stamps_s = drive.frame_timestamps_ns() / 1e9
    print(f"\n{'track':>5} {'class':<8} {'frames':>8} {'path m':>7} {'net m':>6} {'m/s':>5}  decision")
    for t in drive.tracklets:
        xy = world_positions(t, drive.T_world_imu, drive.calibration.T_imu_velo)[:, :2]
        extent = float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0)))
        net = float(np.linalg.norm(xy[-1] - xy[0]))
        mean_speed = net / (stamps_s[t.last_frame] - stamps_s[t.first_frame])
        moving = states[t.track_id]
        decision = "moving" if all(moving) else "static" if not any(moving) else f"mixed {sum(moving)}/{len(moving)}"
        print(
            f"{t.track_id:>5} {t.object_type:<8} {t.first_frame:>3}-{t.last_frame:<4} {extent:7.2f} {net:6.2f} {mean_speed:5.2f}  {decision}"
        )
        assert len(moving) == t.num_frames
        # On this drive every object is either clearly parked or clearly under way.
        if extent < 1.0:
            assert decision == "static", t.track_id
        else:
            assert extent > 10 and mean_speed > 3 and decision == "moving", t.track_id
    counts = Counter(t.object_type for t in drive.tracklets if all(states[t.track_id]))
    assert counts == {"Tram": 1, "Cyclist": 2}


def test_the_mcap_librarys_own_reader_decodes_every_message(labelled_sample):
    by_topic: Counter[str] = Counter()
    schemas = {}
    with open(labelled_sample, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
                assert decoded["timestamp_ns"] == message.log_time
            by_topic[channel.topic] += 1
            schemas[channel.topic] = schema.name
        for _, _, _, decoded in reader.iter_decoded_messages(
            topics=[TOPIC_IMAGE, TOPIC_CALIBRATION, TOPIC_TF, TOPIC_OBJECTS, TOPIC_BEV, TOPIC_FRONT_VIEW]
        ):
            assert decoded.ByteSize() > 0
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert schemas == {
        TOPIC_IMAGE: "foxglove.CompressedImage",
        TOPIC_CALIBRATION: "foxglove.CameraCalibration",
        TOPIC_TF: "foxglove.FrameTransforms",
        TOPIC_OBJECTS: "foxglove.SceneUpdate",
        TOPIC_BEV: "foxglove.Grid",
        TOPIC_FRONT_VIEW: "foxglove.CompressedImage",
        TOPIC_RECORDS: "bevmod.FrameLabels",
    }
    assert by_topic[TOPIC_IMAGE] == 6
    assert all(by_topic[t] == 108 for t in schemas if t != TOPIC_IMAGE)
    dataset = json.loads(metadata["bevmod.dataset"]["json"])
    assert {"grid", "label_config", "provenance", "drives", "overrides", "statistics"} <= set(dataset)
    assert len(dataset["drives"][DRIVE]["content_sha256"]) == 64


def test_records_follow_the_published_json_schema(labelled_sample):
    published = json.loads((DATA_CARDS / "bevmod-frame-labels.schema.json").read_text())
    assert published == FRAME_LABELS_SCHEMA
    validator = jsonschema.Draft202012Validator(FRAME_LABELS_SCHEMA)
    with LabelsReader(labelled_sample) as labels:
        for key in labels.frames:
            validator.validate(labels.record(key.drive, key.frame))


def test_masks_and_statistics_agree_with_the_records(labelled_sample):
    with LabelsReader(labelled_sample) as labels:
        counted: Counter[tuple[str, bool]] = Counter()
        for key in labels.frames:
            record = labels.record(key.drive, key.frame)
            labelled = [o for o in record["objects"] if o["labelled"]]
            bev = labels.bev(key.drive, key.frame)
            front = labels.front_view(key.drive, key.frame)
            assert bev.moving.any() == any(o["moving"] for o in labelled)
            assert bev.static.any() == any(not o["moving"] for o in labelled)
            assert (bev.class_id > 0).sum() == (bev.moving | bev.static).sum()
            assert set(np.unique(front)) <= {0, 1, 2}
            counted.update((o["class"], o["moving"]) for o in labelled)
        table = labels.dataset["statistics"]["per_class"]
    assert all(table[c]["moving"] == counted[(c, True)] and table[c]["static"] == counted[(c, False)] for c in table)
    assert table["Car"] == {"static": counted[("Car", False)], "moving": 0, "total": counted[("Car", False)]}
    assert table["Cyclist"]["moving"] > 0


def test_the_camera_pose_of_every_frame_is_the_drives_own(labelled_sample, kitti_sample):
    """`T_world_camera` from the /tf messages equals OXTS and calibration composed directly."""
    drive = find_drives(kitti_sample)[0]
    T_imu_cam2 = invert(drive.calibration.T_cam2_imu)
    with LabelsReader(labelled_sample) as labels:
        for frame in (0, 57, 107):
            expected = drive.T_world_imu[frame] @ T_imu_cam2
            # 1e-6: KITTI's calibration rotations are orthonormal to ~1e-7 only, a quaternion makes them exact
            np.testing.assert_allclose(labels.T_world_camera(drive.name, frame), expected, atol=1e-6)
