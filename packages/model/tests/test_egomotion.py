"""Ego-motion inputs on exact flow: a static world seen from a camera whose motion is known."""

import numpy as np
import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_core.geometry import make_transform, rot_x, rot_y, rot_z
from bevmod_model import ModelConfig
from bevmod_model.egomotion import ego_fields, ego_motion_channels, optical_centre_motion
from bevmod_model.inputs import flow_tensor, network_inputs
from bevmod_model.mirror import mirrored_inputs

SIZE = (160, 48)  # (width, height)
# KITTI's P_rect_02 at a quarter of its size, with its (small) offset of the optical centre kept
P = np.array([[180.0, 0.0, 80.5, 11.0], [0.0, 180.0, 22.3, 0.05], [0.0, 0.0, 1.0, 0.001]])


def exact_flow(depth: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """(H, W, 2) flow of a static world at ``depth`` (optical-centre z per pixel of frame t-1) under ``motion``."""
    K = P[:, :3]
    offset = np.linalg.solve(K, P[:, 3])
    height, width = depth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
    points = depth[..., None] * (pixels @ np.linalg.inv(K).T) - offset  # camera coordinates of frame t-1
    moved = points @ motion[:3, :3].T + motion[:3, 3]
    projected = np.concatenate([moved, np.ones_like(depth)[..., None]], axis=-1) @ P.T
    return projected[..., :2] / projected[..., 2:3] - pixels[..., :2]


def scene_depth() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform(4.0, 60.0, size=SIZE[::-1])


def normalised(flow: np.ndarray) -> np.ndarray:
    return flow_tensor(flow.astype(np.float32), SIZE).numpy().astype(np.float64)


def test_a_pure_rotation_derotates_to_no_flow():
    motion = make_transform(rot_y(0.03) @ rot_x(-0.01) @ rot_z(0.004), np.zeros(3))
    motion[:3, 3] = motion[:3, :3] @ np.linalg.solve(P[:, :3], P[:, 3]) - np.linalg.solve(P[:, :3], P[:, 3])
    flow = exact_flow(scene_depth(), motion)
    assert np.abs(flow).max() > 2.0  # the rotation moves pixels by several pixels
    channels = ego_motion_channels(normalised(flow), P, motion)
    derotated_px = channels[:2] * np.array(SIZE)[:, None, None]
    assert np.abs(derotated_px).max() < 1e-3
    assert np.abs(channels[2:]).max() < 1e-6  # no translation: no translational field


def test_static_points_flow_radially_from_the_focus_of_expansion_by_their_depth():
    motion = make_transform(rot_y(0.02) @ rot_x(0.005), [0.1, -0.02, -1.2])  # forward 1.2 m, turning
    depth = scene_depth()
    channels = ego_motion_channels(normalised(exact_flow(depth, motion)), P, motion).astype(np.float64)
    scale = np.array(SIZE)[:, None, None]
    derotated, tau = np.moveaxis(channels[:2] * scale, 0, -1), np.moveaxis(channels[2:] * scale, 0, -1)
    # parallel to tau = t_z (e - q): along the line through the focus of expansion
    cross = derotated[..., 0] * tau[..., 1] - derotated[..., 1] * tau[..., 0]
    sine = cross / (np.linalg.norm(derotated, axis=-1) * np.linalg.norm(tau, axis=-1))
    assert np.abs(sine).max() < 1e-3
    # and away from it under forward motion (tau and the derotated flow point the same way)
    assert ((derotated * tau).sum(-1) > 0).all()
    # its length gives the depth: derotated = tau / (d w + t_z)
    K, R, t = optical_centre_motion(P, motion)
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=np.float64), np.arange(SIZE[1], dtype=np.float64))
    w = (np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T @ R.T)[..., 2]
    recovered = ((tau * derotated).sum(-1) / (derotated**2).sum(-1) - t[2]) / w
    # float32 flow (as the network gets it) limits the far points most
    assert np.median(np.abs(recovered - depth) / depth) < 1e-3
    assert np.percentile(np.abs(recovered - depth) / depth, 95) < 2e-2


def test_the_rotational_flow_is_that_of_points_at_infinity():
    motion = make_transform(rot_y(-0.04), [0.0, 0.0, -1.0])
    rotational, _ = ego_fields(P, motion, SIZE)
    far = exact_flow(np.full(SIZE[::-1], 1e9), motion)
    assert np.abs(rotational - far).max() < 1e-4


def test_a_moving_point_departs_from_the_static_pattern():
    motion = make_transform(np.eye(3), [0.0, 0.0, -1.0])
    depth = np.full(SIZE[::-1], 20.0)
    flow = exact_flow(depth, motion)
    flow[20:30, 100:120, 0] += 3.0  # something crossing the road
    channels = ego_motion_channels(normalised(flow), P, motion)
    derotated, tau = channels[:2], channels[2:]
    cross = np.abs(derotated[0] * tau[1] - derotated[1] * tau[0])
    assert cross[20:30, 100:120].min() > 10 * cross[:10].max()


def test_ego_motion_is_four_channels_of_the_flow_stream_and_needs_the_camera_motion():
    config = ModelConfig(ego_motion=True, input_size=SIZE)
    assert config.motion_channels == 4
    assert ModelConfig(input_size=SIZE).motion_channels == 2
    with pytest.raises(ConfigError, match="need motion 'flow'"):
        ModelConfig(motion="rgb_prev", ego_motion=True)
    image = np.zeros((96, 320, 3), np.uint8)
    flow = np.zeros((96, 320, 2), np.float32)
    P_image = P.copy()
    P_image[:2] *= 2
    with pytest.raises(ValueError, match="camera's motion"):
        network_inputs(config, image, P_image, flow=flow)
    motion = make_transform(rot_y(0.01), [0.0, 0.0, -1.0])
    item = network_inputs(config, image, P_image, flow=flow, camera_motion=motion)
    assert item["motion"].shape == (4, SIZE[1], SIZE[0]) and item["motion"].dtype == torch.float32


def test_mirrored_ego_fields_negate_both_u_channels():
    config = ModelConfig(ego_motion=True, input_size=SIZE)
    motion = make_transform(rot_y(0.02), [0.1, 0.0, -1.0])
    flow = exact_flow(scene_depth(), motion)
    item = network_inputs(config, np.zeros((48, 160, 3), np.uint8), P, flow=flow.astype(np.float32),
                          camera_motion=motion)  # fmt: skip
    batch = {key: value[None] for key, value in item.items()}
    mirrored = mirrored_inputs(batch, "flow")["motion"][0]
    # the mirror about the principal point (u = 80.5) swaps columns 80 and 81: u flips sign, v stays
    assert torch.allclose(mirrored[0::2, :, 80], -item["motion"][0::2, :, 81], atol=1e-6)
    assert torch.allclose(mirrored[1::2, :, 80], item["motion"][1::2, :, 81], atol=1e-6)
