"""The rendering: perspective through P, the id buffer against the tracklets, and the flow ground truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from bevmod_core.geometry import box_corners, invert, rot_z
from bevmod_core.kitti import Occlusion, Truncation, find_drives
from bevmod_synth.camera import Camera, render, sensor_noise
from bevmod_synth.flow import UNKNOWN, read_flo
from bevmod_synth.scene import build_scene


def _agent_of(scene, obj, frame) -> int:
    """The scene agent a ground-truth object is: the one at its true world position."""
    f = frame - obj["first_frame"]
    centre = np.r_[obj["center_world"][f], 1.0]
    x, y = (scene.T_map_imu[0] @ centre)[:2]
    distances = [np.hypot(t.x[frame] - x, t.y[frame] - y) for t in scene.tracks]
    assert min(distances) < 1e-6
    return int(np.argmin(distances))


@pytest.mark.parametrize("frame", [0, 6, 11])
def test_the_id_buffer_fills_the_projected_tracklet_boxes(exact_root, exact_config, frame):
    """Each fully visible object covers its projected box through P, and nothing outside it."""
    drive = find_drives(exact_root)[0]
    calib = drive.calibration
    truth = json.loads((drive.path / "ground_truth.json").read_text())
    scene = build_scene(exact_config.seed, 1, exact_config.frames)
    camera = Camera(calib.P_cam2(exact_config.image_size), exact_config.image_size)
    T_map_cam = scene.T_map_imu[frame] @ invert(calib.T_cam2_imu)
    shot = render(camera, T_map_cam, scene.prims_at(frame), scene.ground, scene.lighting, scene.texture_seed)
    written = sensor_noise(shot.rgb, (exact_config.seed, 1, frame))
    np.testing.assert_array_equal(written, drive.image(frame), "the written frame is this rendering")
    w = exact_config.image_size[0]
    checked = 0
    for tracklet, obj in zip(drive.tracklets, truth["objects"], strict=True):
        k = frame - tracklet.first_frame
        if not 0 <= k < tracklet.num_frames:
            continue
        agent = _agent_of(scene, obj, frame)
        mask = shot.owner == agent
        tx, ty, tz, _, _, rz = tracklet.poses[k]
        l_, w_, h_ = tracklet.size_lwh
        corners = box_corners(np.array([l_, w_, h_])) @ rot_z(rz).T + [tx, ty, tz]
        cam = (calib.T_cam2_velo @ np.c_[corners, np.ones(8)].T).T[:, :3]
        if cam[:, 2].min() < 0.5:
            assert not mask[:, : w // 2].any() or tracklet.truncation[k] != Truncation.IN_IMAGE
            continue
        uv, _ = camera.project(cam)
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        inside = np.zeros_like(mask)
        inside[max(v0, 0) : max(v1, 0), max(u0, 0) : max(u1, 0)] = True
        assert not (mask & ~inside).any(), f"object {tracklet.track_id} drawn outside its projected box"
        full_view = tracklet.occlusion[k] == Occlusion.VISIBLE and tracklet.truncation[k] == Truncation.IN_IMAGE
        if full_view and tracklet.object_type in ("Car", "Van", "Truck"):
            tight = np.prod(uv.max(axis=0) - uv.min(axis=0))
            assert mask.sum() > 0.3 * tight, f"object {tracklet.track_id} barely drawn in its box"
            checked += 1
    assert checked > 0


def test_flow_warps_the_previous_frame_onto_the_next(exact_root, exact_config):
    """Sampling frame t at x + flow(x) gives frame t-1 back wherever the flow is valid."""
    errors, baseline, valid_share, moving_pixels = [], [], [], 0
    for drive in find_drives(exact_root):
        for t in range(1, exact_config.frames, 3):
            flow = read_flo(drive.path / "flow" / f"{t:010d}.flo")
            valid = cv2.imread(str(drive.path / "flow" / f"{t:010d}_valid.png"), cv2.IMREAD_UNCHANGED) > 0
            assert flow.shape == (94, 310, 2) and flow.dtype == np.float32
            assert np.all(np.abs(flow[valid]) < 400) and not np.any(flow[valid] == UNKNOWN)
            before, after = drive.image(t - 1).astype(np.float32), drive.image(t).astype(np.float32)
            h, w = valid.shape
            x, y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
            warped = cv2.remap(after, x + flow[..., 0], y + flow[..., 1], cv2.INTER_LINEAR)
            errors.append(np.abs(warped - before).mean(axis=2)[valid])
            baseline.append(np.abs(after - before).mean(axis=2)[valid])
            valid_share.append(valid.mean())
            moving_pixels += int((np.linalg.norm(flow, axis=2)[valid] > 1.0).sum())
    err, base = np.concatenate(errors), np.concatenate(baseline)
    assert np.median(valid_share) > 0.6
    assert moving_pixels > 1000, "the drives move"
    assert np.median(err) < 3.0 and np.mean(err) < 0.5 * np.mean(base)
    assert np.mean(err < 12) > 0.85
