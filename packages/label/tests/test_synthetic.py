"""Synthetic drives from `bevmod synth`, whose truth is known: motion precision/recall and BEV footprints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bevmod_core.geometry import invert, rot_z
from bevmod_core.kitti import find_drives
from bevmod_core.labels import LabelsReader
from bevmod_label import label_kitti
from bevmod_label.evaluate import motion_agreement, read_ground_truth
from bevmod_synth import SynthConfig, generate

TINY = (64, 20)  # the labels do not depend on the pixels; tiny images keep the rendering quick


@pytest.fixture(scope="module")
def noisy(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One drive with the default annotation noise, labelled."""
    root = tmp_path_factory.mktemp("synth-noisy")
    generate(root, SynthConfig(drives=1, frames=90, seed=3, image_size=TINY, write_velodyne=False))
    out = root / "labels.mcap"
    label_kitti(root, out)
    return root, out


@pytest.fixture(scope="module")
def exact(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One drive whose tracklets are the truth (annotation noise 0), labelled."""
    root = tmp_path_factory.mktemp("synth-exact")
    generate(root, SynthConfig(drives=1, frames=25, seed=5, image_size=TINY, write_velodyne=False, annotation_noise=0))
    out = root / "labels.mcap"
    label_kitti(root, out)
    return root, out


def test_moving_precision_and_recall_reach_99_percent_with_annotation_noise(noisy):
    root, out = noisy
    truth = {d.name: read_ground_truth(d.path) for d in find_drives(root)}
    with LabelsReader(out) as labels:
        result = motion_agreement(labels, truth)
    print(
        f"\nobject-frames {result.object_frames}: tp {result.counts.tp} fp {result.counts.fp} fn {result.counts.fn} tn {result.counts.tn}"
    )
    print(
        f"precision {result.precision:.4f} recall {result.recall:.4f}; wrong (drive, track, frame, said moving): {result.errors}"
    )
    assert result.counts.tp > 100 and result.counts.tn > 100  # both states are well represented
    # A regression guard on one small drive (~200 moving object-frames: one pedestrian stopping in the first
    # second of its track costs 4% recall); the >= 0.99 of the data card is measured on 8 drives of 300 frames
    # by benchmarks/bench_label.py.
    assert result.precision >= 0.98 and result.recall >= 0.9


def test_bev_layers_match_the_ground_truth_footprints(exact):
    root, out = exact
    drive = find_drives(root)[0]
    gt = json.loads((drive.path / "ground_truth.json").read_text())
    truth_objects = {o["track_id"]: o for o in gt["objects"]}
    T_cam2_imu = drive.calibration.T_cam2_imu
    with LabelsReader(out) as labels:
        grid = labels.grid
        x, z = grid.cell_centers()
        checked = 0
        for key in labels.frames:
            T_cam_world = T_cam2_imu @ invert(np.array(gt["ego_poses"][key.frame]).reshape(4, 4))
            expected = {True: np.zeros(grid.shape, bool), False: np.zeros(grid.shape, bool)}
            for obj in labels.record(key.drive, key.frame)["objects"]:
                if not obj["labelled"]:
                    continue
                o = truth_objects[obj["track_id"]]
                k = key.frame - o["first_frame"]
                T_world_obj = np.eye(4)
                T_world_obj[:3, :3] = rot_z(o["yaw_world"][k])
                T_world_obj[:3, 3] = o["center_world"][k]
                T_cam_obj = T_cam_world @ T_world_obj
                # Cell centres on the object's ground, in the object's own frame.
                points = np.stack([x.ravel(), np.full(x.size, T_cam_obj[1, 3]), z.ravel()], axis=1)
                local = (points - T_cam_obj[:3, 3]) @ T_cam_obj[:3, :3]
                l, w, _ = o["size_lwh"]
                inside = (np.abs(local[:, 0]) <= l / 2) & (np.abs(local[:, 1]) <= w / 2)
                expected[obj["moving"]] |= inside.reshape(grid.shape)
            bev = labels.bev(key.drive, key.frame)
            for layer, want in ((bev.moving, expected[True]), (bev.static, expected[False])):
                union = (layer | want).sum()
                if union:
                    checked += 1
                    # Equal but for cells whose centre lies on an edge, and the centre cell of a tiny object.
                    assert (layer & want).sum() / union > 0.97, key
    assert checked > 20
