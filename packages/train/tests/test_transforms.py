"""Augmentation keeps the camera-to-BEV relation true; the photometric jitter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_core.geometry import make_transform, rot_x, rot_y
from bevmod_core.grid import BEVGrid
from bevmod_model.egomotion import ego_motion_channels
from bevmod_model.inputs import IMAGENET_MEAN, IMAGENET_STD, flow_tensor, rgb_tensor
from bevmod_train.transforms import (
    flip_about_principal_point,
    flip_flow,
    flipped,
    flipped_projection,
    jitter,
    zoomed,
)

# KITTI's camera-2 intrinsics at the real sample's 497x150 (principal point off the image centre, 248).
WIDTH, HEIGHT = 497, 150
P = np.array([[288.6, 0.0, 243.9, 0.0], [0.0, 288.6, 69.2, 0.0], [0.0, 0.0, 1.0, 0.0]])
MIRROR = np.diag([-1.0, 1.0, 1.0])


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    uvw = P @ np.append(X, 1.0)
    return uvw[:2] / uvw[2]


def blob_image(center: np.ndarray) -> np.ndarray:
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    blob = np.exp(-((u - center[0]) ** 2 + (v - center[1]) ** 2) / (2 * 1.5**2))
    return (255 * blob).astype(np.float32)


def centroid(image: np.ndarray) -> np.ndarray:
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    return np.array([(u * image).sum(), (v * image).sum()]) / image.sum()


@pytest.mark.parametrize("X", [np.array([4.0, 1.2, 15.0]), np.array([-7.5, 1.65, 30.0]), np.array([0.6, 0.5, 8.0])])
def test_flipped_image_is_the_mirror_world_seen_by_the_same_camera(X):
    image = blob_image(project(P, X))
    flipped = flip_about_principal_point(image, cx=P[0, 2])
    P_flipped = flipped_projection(P)
    np.testing.assert_allclose(P_flipped, P)  # the same camera: the model's camera-to-BEV relation holds
    np.testing.assert_allclose(centroid(flipped), project(P_flipped, MIRROR @ X), atol=0.02)
    # A flip about the image centre would put the point 2 cx - (W - 1) = -8.2 px off.
    naive = image[:, ::-1]
    assert abs(centroid(naive)[0] - project(P, MIRROR @ X)[0]) > 8


def test_mirrored_bev_cell_is_the_mirrored_column_on_a_symmetric_grid():
    grid = BEVGrid()
    x, z = np.array([4.1, -7.3, 0.2]), np.array([15.0, 30.0, 8.0])
    col, row = grid.to_pixel(x, z)
    col_m, row_m = grid.to_pixel(-x, z)
    np.testing.assert_array_equal(np.floor(col_m), grid.cols - 1 - np.floor(col))
    np.testing.assert_array_equal(row_m, row)


def test_flipped_projection_holds_for_any_camera():
    rng = np.random.default_rng(0)
    K = np.array([[700.0, 0.3, 601.0], [0.0, 705.0, 180.0], [0.0, 0.0, 1.0]])
    P_any = K @ np.hstack([np.eye(3), rng.normal(size=(3, 1))])
    P_flipped = flipped_projection(P_any)
    cx = P_any[0, 2]
    for X in rng.uniform([-10, -1, 5], [10, 2, 40], size=(5, 3)):
        u, v = project(P_any, X)
        np.testing.assert_allclose(project(P_flipped, MIRROR @ X), [2 * cx - u, v])


def test_flow_mirrors_with_u_negated():
    flow = np.zeros((6, 20, 2), dtype=np.float32)
    flow[3, 4] = (2.5, -1.0)  # the point at column 4 moves right and up
    flipped = flip_flow(flow, cx=9.0)
    np.testing.assert_allclose(flipped[3, 14], (-2.5, -1.0))  # column 2 cx - 4, moving left and up
    assert np.count_nonzero(flipped) == 2


def test_jitter():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(8, 10, 3), dtype=np.uint8)
    x = rgb_tensor(image, (10, 8))
    torch.testing.assert_close(jitter(x, (1.0, 1.0, 1.0)), x)
    colours = jitter(x, (0.5, 1.0, 1.0)) * torch.tensor(IMAGENET_STD).view(3, 1, 1) + torch.tensor(IMAGENET_MEAN).view(
        3, 1, 1
    )
    assert colours.mean().item() == pytest.approx(image.mean() / 255 / 2, abs=1e-3)
    grey = jitter(x, (1.0, 1.0, 0.0)) * torch.tensor(IMAGENET_STD).view(3, 1, 1) + torch.tensor(IMAGENET_MEAN).view(
        3, 1, 1
    )
    torch.testing.assert_close(grey.max(dim=0).values, grey.min(dim=0).values)


def test_zoom_scales_about_the_principal_point_and_tells_the_camera():
    """A world point projects with the zoomed P exactly where the zoomed image shows it; flow grows, depth stays."""
    P = np.array([[100.0, 0.0, 40.0, 0.5], [0.0, 100.0, 20.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    X = np.array([1.2, 0.6, 10.0, 1.0])  # a point 10 m ahead
    u, v = (P @ X)[:2] / (P @ X)[2]  # (52.05, 26.0)
    rgb, flow, depth = torch.zeros(3, 48, 96), torch.zeros(2, 48, 96), torch.zeros(48, 96)
    col, row = round(u), round(v)
    rgb[:, row, col], flow[:, row, col], depth[row, col] = 1.0, torch.tensor([0.05, -0.01]), 10.0
    target = torch.zeros(2, 10, 10, dtype=torch.bool)
    item = {"rgb": rgb, "motion": flow, "depth": depth, "target": target, "P": torch.from_numpy(P).float()}
    out = zoomed(item, 1.2, bev_target=True, motion="flow")
    P2 = out["P"].double().numpy()
    u2, v2 = (P2 @ X)[:2] / (P2 @ X)[2]
    assert (u2, v2) == pytest.approx((40 + 1.2 * (u - 40), 20 + 1.2 * (v - 20)))  # about (cx, cy)
    brightest = np.unravel_index(out["rgb"][0].argmax().item(), (48, 96))
    assert abs(brightest[0] - (20 + 1.2 * (row - 20))) <= 1 and abs(brightest[1] - (40 + 1.2 * (col - 40))) <= 1
    r, c = np.nonzero(out["depth"].numpy())
    assert set(out["depth"][r, c].tolist()) == {10.0}  # camera z does not change with the focal length
    peak = out["motion"][:, brightest[0], brightest[1]]
    assert peak[0] > 0 and peak[0] / out["rgb"][0].max() == pytest.approx(1.2 * 0.05, rel=1e-2)  # flow x 1.2
    assert torch.equal(out["target"], target)  # the world did not move: the BEV target stays


def test_zoom_is_refused_for_a_view_transform_that_does_not_take_the_camera():
    from bevmod_train import preset

    with pytest.raises(ConfigError, match="does not take it"):
        preset("tiny", "flow", zoom=0.1)
    assert preset("tiny", "depth", zoom=0.1).zoom == 0.1


def test_flipped_ego_motion_fields_are_those_of_the_mirrored_world():
    """The derotated flow and tau of a wall 12 m ahead, flipped, are what the camera sees in the mirror world."""
    size = (WIDTH, HEIGHT)

    def ego_fields_of(motion: np.ndarray) -> torch.Tensor:
        u, v = np.meshgrid(np.arange(WIDTH, dtype=np.float64), np.arange(HEIGHT, dtype=np.float64))
        pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
        points = 12.0 * pixels @ np.linalg.inv(P[:, :3]).T
        moved = (points @ motion[:3, :3].T + motion[:3, 3]) @ P[:, :3].T
        flow = (moved[..., :2] / moved[..., 2:3] - u[..., None] * [1, 0] - v[..., None] * [0, 1]).astype(np.float32)
        return torch.from_numpy(ego_motion_channels(flow_tensor(flow, size).numpy(), P, motion))

    motion = make_transform(rot_y(0.03) @ rot_x(0.01), [0.3, -0.05, -1.1])
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    item = {"rgb": torch.zeros(3, HEIGHT, WIDTH), "motion": ego_fields_of(motion), "depth": torch.zeros(HEIGHT, WIDTH),
            "target": torch.zeros(2, 4, 4, dtype=torch.bool), "P": torch.from_numpy(P.astype(np.float32))}  # fmt: skip
    seen_flipped = flipped(item, bev_target=True, motion="flow")["motion"]
    in_the_mirror = ego_fields_of(mirror @ motion @ mirror)
    inside = slice(10, WIDTH - 10)  # the flip brings zeros in at the border
    torch.testing.assert_close(seen_flipped[..., inside], in_the_mirror[..., inside], atol=2e-4, rtol=0)
