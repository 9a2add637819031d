"""Ego-motion inputs on synthetic drives with exact flow and poses, and through train, eval, predict and export."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from bevmod_cli.testing import bevmod_ok
from bevmod_core.errors import InputError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import FRONT_VIEW_MOVING, LabelsReader
from bevmod_core.samples import usable_samples
from bevmod_eval.scoring import EvalFrames
from bevmod_model import load_checkpoint
from bevmod_model.egomotion import ego_motion_channels, optical_centre_motion
from bevmod_model.inputs import flow_tensor
from bevmod_pipeline.predict import Frame, _camera_motion, _drives
from bevmod_synth.flow import read_flo
from bevmod_train import load_run_config
from bevmod_train.data import _RawSamples


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """Two synthetic drives of three frames with exact flow, their labels (poses, LiDAR depth) and DIS flow."""
    folder = tmp_path_factory.mktemp("ego")
    kitti, labels, flow = folder / "kitti", folder / "labels.mcap", folder / "flow.h5"
    bevmod_ok("synth", str(kitti), "--drives", "2", "--frames", "3", "--size", "310x94", "--write-flow", "--seed", "3")
    bevmod_ok("label", str(kitti), "--out", str(labels), "--workers", "1")
    bevmod_ok("flow", str(labels), "--out", str(flow), "--workers", "1")
    return kitti, labels, flow


def test_static_points_derotate_to_flow_from_the_focus_of_expansion_that_gives_their_depth(drives):
    kitti, labels_path, _ = drives
    with LabelsReader(labels_path) as labels:
        drive, frame = labels.drives[0], 2
        camera, motion = labels.camera(drive), labels.camera_motion(drive, frame)
        depth, front = labels.depth(drive, frame - 1), labels.front_view(drive, frame - 1)  # the flow's pixels
    exact = next(kitti.glob(f"*/{drive}/flow/{frame:010d}.flo"))
    flow = read_flo(exact)
    valid = cv2.imread(str(exact).replace(".flo", "_valid.png"), cv2.IMREAD_GRAYSCALE) > 0
    size = (camera.width, camera.height)
    normalised = flow_tensor(np.where(valid[..., None], flow, 0.0).astype(np.float32), size).numpy()
    channels = ego_motion_channels(normalised, camera.P, motion).astype(np.float64) * np.array(size * 2)[:, None, None]
    derotated, tau = np.moveaxis(channels[:2], 0, -1), np.moveaxis(channels[2:], 0, -1)
    length = np.linalg.norm(derotated, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sine = (derotated[..., 0] * tau[..., 1] - derotated[..., 1] * tau[..., 0]) / (
            length * np.linalg.norm(tau, axis=-1)
        )
    static = valid & (front == 0) & (depth > 0) & (length > 0.5)  # scenery and road with a LiDAR return
    assert static.sum() > 1000
    assert np.percentile(np.abs(sine[static]), 99) < 1e-4  # radial from the focus of expansion
    K, R, t = optical_centre_motion(camera.P, motion)
    u, v = np.meshgrid(np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64))
    w = (np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T @ R.T)[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        from_parallax = ((tau * derotated).sum(-1) / length**2 - t[2]) / w
    error = np.abs(from_parallax - depth)[static] / depth[static]
    # the LiDAR return lies somewhere in its pixel, the flow at the pixel's centre: a few per cent on steep ground
    assert np.median(error) < 0.02 and np.percentile(error, 90) < 0.05
    moving = valid & (front == FRONT_VIEW_MOVING) & (length > 0.5)
    assert moving.sum() > 20
    assert np.median(np.abs(sine[moving])) > 30 * np.percentile(np.abs(sine[static]), 90)


@pytest.mark.slow
def test_ego_motion_inputs_through_train_eval_predict_and_export(drives, tmp_path):
    kitti, labels_path, flow_path = drives
    run = tmp_path / "run"
    bevmod_ok("train", str(labels_path), str(flow_path), "--out", str(run), "--preset", "tiny", "--epochs", "1",
              "--batch-size", "2", "--val-drives", "*_0002_sync", "--workers", "0", "--set", "model.ego_motion=true",
              "--set", "model.encoder_width=8")  # fmt: skip
    config = load_run_config(run)
    assert config.model.ego_motion and load_checkpoint(run / "best.pt").config.motion_channels == 4
    bevmod_ok("eval", str(run / "best.pt"), "--labels", str(labels_path), "--flow", str(flow_path), "--out",
              str(tmp_path / "eval"), "--speed-iterations", "1")  # fmt: skip
    result = bevmod_ok("predict", str(run / "best.pt"), str(kitti), "--out", str(tmp_path / "predict"))
    assert "4 frames of 2 drive(s)" in result.stdout
    bevmod_ok("export", str(run / "best.pt"), "--out", str(tmp_path / "model.onnx"))

    # the same inputs in training (before augmentation, stored as float16), evaluation and prediction
    with LabelsReader(labels_path) as labels, FlowCacheReader(flow_path) as flow:
        samples = usable_samples(labels, flow)
        trained = _RawSamples(labels, flow, samples, config)
        scored = EvalFrames(labels, flow, samples, config.model)
        for number, sample in enumerate(samples):
            seen_in_eval = scored[number]["motion"]
            assert torch.allclose(trained[number]["motion"].float(), seen_in_eval, atol=2e-3, rtol=1e-2)
            frames = {f.frame: f for name, it, _ in _drives(kitti, sample.drive) for f in it}
            from_oxts = _camera_motion(frames[sample.frame - 1], frames[sample.frame], kitti)
            assert np.allclose(from_oxts, labels.camera_motion(sample.drive, sample.frame), atol=1e-6)


def test_a_network_with_ego_motion_inputs_refuses_frames_without_poses(tmp_path):
    image = np.zeros((4, 4, 3), np.uint8)
    previous = Frame("d", 0, 0, image, np.eye(3, 4), None)
    frame = Frame("d", 1, 1, image, np.eye(3, 4), np.eye(4))
    with pytest.raises(InputError) as refused:
        _camera_motion(previous, frame, tmp_path)
    assert "d frame 1 has no camera poses" in refused.value.one_line() and "\n" not in refused.value.one_line()
