"""Ego-motion inputs: the part of the flow that the camera's own motion explains, from the known poses.

The flow of frame t lies on frame t-1's pixels (forward flow). Let ``(R, t)``
take camera t-1 coordinates to camera t coordinates (centred on the optical
centre) and ``K`` be the intrinsics. A pixel ``p`` of frame t-1 that sees a
static point at depth ``d`` lands at ``x = pi(d K R K^-1 p~ + K t)``. The
rotation alone takes it to ``q = pi(K R K^-1 p~)`` whatever ``d``: the
rotational flow ``q - p``, which the intrinsics give exactly. What is left,

    x - q = tau(q) / (d w + t_z),    tau(q) = (K t)_xy - t_z q,    w = (R K^-1 p~)_z,

is the derotated flow of a static point: parallel to ``tau``, i.e. radial from
the focus of expansion ``e = (K t)_xy / t_z``, with a length that falls with
depth (depth from parallax). A moving point departs from that pattern. The
network gets both fields, ``derotated = flow - (q - p)`` and ``tau(q)``, as
the four channels of its motion stream, normalised by the image's (width,
height) as the flow is (`bevmod_model.inputs`), so that the ratio of the two
is the static world's inverse depth and anything else is motion.

Both fields are linear in the image under a mirror about the principal point
(``u`` negated) and under a zoom about it (scaled), as flow is: the training
augmentation treats them as flow. Computed in float64 and handed over in
float32 whatever the network's precision.
"""

from __future__ import annotations

import numpy as np

EGO_CHANNELS = 2  # tau's (u, v), after the derotated flow's two


def optical_centre_motion(P: np.ndarray, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K, R and t of the motion about the optical centre: P = K [I | k] projects from a frame offset by K^-1 k."""
    K = P[:, :3]
    offset = np.linalg.solve(K, P[:, 3])  # optical-centre coordinates = camera coordinates + offset
    R, t = motion[:3, :3], motion[:3, 3]
    return K, R, t + offset - R @ offset


def ego_fields(P: np.ndarray, motion: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The rotational flow ``q - p`` and ``tau(q)`` (H, W, 2 each, pixels, float64) on the grid of ``size`` (width,
    height) that ``P`` projects into."""
    K, R, t = optical_centre_motion(np.asarray(P, np.float64), np.asarray(motion, np.float64))
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
    rays = pixels @ np.linalg.inv(K).T @ R.T  # R K^-1 p~, per pixel
    q_h = rays @ K.T
    q = q_h[..., :2] / q_h[..., 2:3]
    Kt = K @ t
    tau = Kt[:2] - t[2] * q
    return q - pixels[..., :2], tau


def ego_motion_channels(flow: np.ndarray, P: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """(4, H, W) float32: the derotated flow and tau, each divided by the grid's (width, height).

    ``flow`` (2, H, W) is the observed flow already normalised that way (`bevmod_model.inputs.flow_tensor`), on
    the grid that ``P`` (3, 4) projects into; ``motion`` (4, 4) is the camera's from the previous frame (`bevmod_core.geometry.camera_motion`).
    """
    height, width = flow.shape[1:]
    rotational, tau = ego_fields(P, motion, (width, height))
    scale = np.array([width, height], np.float64)
    derotated = flow.astype(np.float64) - np.moveaxis(rotational / scale, -1, 0)
    return np.concatenate([derotated, np.moveaxis(tau / scale, -1, 0)]).astype(np.float32)
