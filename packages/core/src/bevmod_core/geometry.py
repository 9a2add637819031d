"""Rigid transforms as 4x4 homogeneous matrices, named ``T_<to>_<from>``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def make_transform(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform, without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def camera_motion(T_world_previous: np.ndarray, T_world_current: np.ndarray) -> np.ndarray:
    """``T_current_previous``: a sensor's motion between two poses, taking its earlier coordinates to its later ones."""
    return invert(np.asarray(T_world_current, np.float64)) @ np.asarray(T_world_previous, np.float64)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def project(P: np.ndarray, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) rectified-camera points with a 3x4 matrix: (N, 2) pixels and (N,) depth."""
    points_cam = np.asarray(points_cam, dtype=np.float64)
    h = points_cam @ P[:, :3].T + P[:, 3]
    depth = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[:, :2] / depth[:, None]
    return uv, depth


def box_corners(size_lwh: np.ndarray) -> np.ndarray:
    """The 8 corners of a box in its own frame (x along length, y along width, z up, origin at bottom centre)."""
    l, w, h = size_lwh
    x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * l / 2
    y = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    z = np.array([0, 0, 0, 0, 1, 1, 1, 1]) * h
    return np.stack([x, y, z], axis=1).astype(np.float64)
