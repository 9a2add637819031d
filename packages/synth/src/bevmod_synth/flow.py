"""Exact optical-flow ground truth from the rendering, frame t-1 to frame t.

Every pixel of frame t-1 sees a surface point; that point moves with its
object (or stays, for scenery and ground) to frame t and is projected with the
camera pose at t: the difference is the flow. Sky pixels are directions at
infinity and move by the camera's rotation only. A pixel is valid where its
point lands inside frame t and is what frame t shows there (the same object,
and a depth within 1 % + 5 cm of the nearest pixel's, plus the depth step to
that pixel's neighbours): KITTI's "non-occluded" flow.

Files, per frame t >= 1 of a drive (``flow/<t:010d>...``):

- ``.flo``: Middlebury flow, float32 (u, v) in pixels at the image size, at the
  pixels of frame t-1 (forward flow); 1e10 where the point is behind the camera at t;
- ``_valid.png``: uint8, 255 where the flow is valid (non-occluded, in the image), else 0.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from bevmod_core.geometry import invert
from bevmod_synth.camera import NEAR, Camera, CameraFrame, Rays
from bevmod_synth.raycast import rotate
from bevmod_synth.scene import DriveScene

UNKNOWN = 1e10  # Middlebury's "unknown flow" (anything above 1e9)
FLO_MAGIC = b"PIEH"


def flow_ground_truth(
    camera: Camera,
    scene: DriveScene,
    frame: int,
    before: CameraFrame,
    after: CameraFrame,
    T_imu_cam: np.ndarray,
    rays: Rays,
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 2) float32 flow from ``frame - 1`` (rendered as ``before``) to ``frame`` (``after``), and validity."""
    w, h = camera.size
    T_cam_map = invert(scene.T_map_imu[frame] @ T_imu_cam)
    points = before.points.copy()
    for agent in np.unique(before.owner[before.owner >= 0]):
        m = before.owner == agent
        T_move = scene.T_map_object(agent, frame) @ invert(scene.T_map_object(agent, frame - 1))
        points[m] = rotate(points[m], T_move[:3, :3]) + T_move[:3, 3]
    cam = rotate(points.reshape(-1, 3), T_cam_map[:3, :3]) + T_cam_map[:3, 3]
    uv, depth = camera.project(cam)
    # sky: a direction, turned by the camera's rotation between the frames
    sky = before.sky.reshape(-1)
    if sky.any():
        R_before = scene.T_map_imu[frame - 1][:3, :3] @ T_imu_cam[:3, :3]
        dirs = rotate(rays.dirs.reshape(-1, 3)[sky], T_cam_map[:3, :3] @ R_before)
        hom = rotate(dirs, camera.P[:, :3])
        uv[sky] = hom[:, :2] / hom[:, 2:3]
        depth[sky] = np.where(hom[:, 2] > 0, np.inf, -np.inf)
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).reshape(-1, 2)
    ahead = depth > NEAR
    flow = np.where(ahead[:, None], uv - grid, UNKNOWN)
    inside = ahead & (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)
    col = np.clip(np.round(uv[:, 0]), 0, w - 1).astype(np.int64)
    row = np.clip(np.round(uv[:, 1]), 0, h - 1).astype(np.int64)
    valid = np.zeros(len(sky), dtype=bool)
    to_sky = inside & sky
    valid[to_sky] = after.sky[row[to_sky], col[to_sky]]
    to_solid = inside & ~sky
    r, c = row[to_solid], col[to_solid]
    same_surface = after.owner[r, c] == before.owner.reshape(-1)[to_solid]
    tolerance = (0.01 * depth[to_solid] + 0.05) + _depth_step(after)[r, c]  # rounding to a pixel moves this much
    valid[to_solid] = ~after.sky[r, c] & same_surface & (np.abs(after.depth[r, c] - depth[to_solid]) < tolerance)
    return flow.reshape(h, w, 2).astype(np.float32), valid.reshape(h, w)


def _depth_step(shot: CameraFrame) -> np.ndarray:
    """How much the depth changes to a neighbouring pixel, per pixel (large on far ground, at edges)."""
    depth = np.where(shot.sky, 1e6, shot.depth)
    step = np.zeros_like(depth)
    dv, du = np.abs(np.diff(depth, axis=0)), np.abs(np.diff(depth, axis=1))
    step[1:] = np.maximum(step[1:], dv)
    step[:-1] = np.maximum(step[:-1], dv)
    step[:, 1:] = np.maximum(step[:, 1:], du)
    step[:, :-1] = np.maximum(step[:, :-1], du)
    return step


def write_flo(path: Path, flow: np.ndarray) -> None:
    """Middlebury ``.flo``: magic, width, height (int32), then float32 (u, v) row by row."""
    h, w = flow.shape[:2]
    header = FLO_MAGIC + np.array([w, h], dtype="<i4").tobytes()
    Path(path).write_bytes(header + np.ascontiguousarray(flow, dtype="<f4").tobytes())


def read_flo(path: Path) -> np.ndarray:
    """(H, W, 2) float32 from a Middlebury ``.flo``."""
    data = Path(path).read_bytes()
    if data[:4] != FLO_MAGIC:
        raise ValueError(f"{path}: not a Middlebury .flo file")
    w, h = np.frombuffer(data[4:12], dtype="<i4")
    return np.frombuffer(data[12:], dtype="<f4").reshape(int(h), int(w), 2).copy()


def write_valid(path: Path, valid: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", valid.astype(np.uint8) * 255)
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    Path(path).write_bytes(data.tobytes())
