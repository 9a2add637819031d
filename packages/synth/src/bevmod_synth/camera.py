"""Camera 2: one ray per pixel through ``P``, so what is drawn projects exactly where ``P`` says.

A pixel (u, v) (integer coordinates at pixel centres, as OpenCV and the
devkit use) sees along ``M⁻¹ (u, v, 1)`` from the camera centre ``-M⁻¹ p₄``,
where ``P = [M | p₄]`` is the projection of rectified camera-2 points at the
image size. The distance along that ray is the projective depth (the third
row of ``P``), which is what the depth buffer holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevmod_core.geometry import invert
from bevmod_synth.raycast import GROUND, NO_HIT, Primitives, cast, intersect, local_normals
from bevmod_synth.textures import ground_albedo, noise, solid_albedo

NEAR = 0.1  # m
MAX_DISTANCE = 300.0  # m of ground the camera sees before the haze takes it
SKY_HORIZON = np.array([0.80, 0.84, 0.88])
SKY_ZENITH = np.array([0.45, 0.60, 0.82])
HAZE_M = 450.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with projection ``P`` (3x4, camera-2 frame) for images of ``size`` (width, height)."""

    P: np.ndarray
    size: tuple[int, int]

    @property
    def centre(self) -> np.ndarray:
        return -np.linalg.solve(self.P[:, :3], self.P[:, 3])

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) directions in the camera frame whose projective depth grows by 1 per unit."""
        w, h = self.size
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)
        return pix @ np.linalg.inv(self.P[:, :3]).T

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixels and (N,) projective depth of camera-frame points."""
        h = points_cam @ self.P[:, :3].T + self.P[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return h[:, :2] / h[:, 2:3], h[:, 2]


@dataclass
class CameraFrame:
    """One rendered frame: the image and, per pixel, depth, the agent seen and the surface point."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) projective depth in m, inf for sky
    owner: np.ndarray  # (H, W) int32 agent index, -1 for scenery, ground and sky
    points: np.ndarray  # (H, W, 3) map-frame surface point (nan for sky)
    sky: np.ndarray  # (H, W) bool
    silhouette: dict[int, int]  # agent index -> pixels its solids cover, occluders ignored


def screen_rects(camera: Camera, T_cam_map: np.ndarray, prims: Primitives) -> list[list[tuple[int, int, int, int]]]:
    """Per solid, the pixel window (row0, row1, col0, col1) its bounding box can cover (empty if none)."""
    w, h = camera.size
    corners = prims.corners() @ T_cam_map[:3, :3].T + T_cam_map[:3, 3]
    rects: list[list[tuple[int, int, int, int]]] = []
    for box in corners:
        z = box[:, 2]
        if z.max() < NEAR or z.min() > MAX_DISTANCE:
            rects.append([])
            continue
        if z.min() < NEAR:
            box = _clip_to_near(box)
        uv, _ = camera.project(box)
        c0, c1 = int(np.floor(uv[:, 0].min())) - 1, int(np.ceil(uv[:, 0].max())) + 2
        r0, r1 = int(np.floor(uv[:, 1].min())) - 1, int(np.ceil(uv[:, 1].max())) + 2
        c0, c1, r0, r1 = max(c0, 0), min(c1, w), max(r0, 0), min(r1, h)
        rects.append([(r0, r1, c0, c1)] if c0 < c1 and r0 < r1 else [])
    return rects


_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]


def _clip_to_near(box: np.ndarray) -> np.ndarray:
    """The corners in front of the near plane plus where the box's edges cross it."""
    z = box[:, 2]
    points = [box[z >= NEAR]]
    for i, j in _EDGES:
        if (z[i] - NEAR) * (z[j] - NEAR) < 0:
            a = (NEAR - z[i]) / (z[j] - z[i])
            points.append((box[i] + a * (box[j] - box[i]))[None])
    return np.concatenate(points)


@dataclass(frozen=True)
class Lighting:
    sun: np.ndarray  # unit vector towards the sun, map frame
    ambient: float = 0.55
    diffuse: float = 0.55


def render(
    camera: Camera,
    T_map_cam: np.ndarray,
    prims: Primitives,
    ground: tuple,
    lighting: Lighting,
    seed: int,
    dirs_cam: np.ndarray | None = None,
) -> CameraFrame:
    """Ray-cast and shade one frame. ``ground`` is (road, crossing_s) for the ground texture."""
    road, crossing_s = ground
    w, h = camera.size
    dirs_cam = camera.ray_directions() if dirs_cam is None else dirs_cam
    R = T_map_cam[:3, :3]
    dirs = dirs_cam @ R.T
    origin = R @ camera.centre + T_map_cam[:3, 3]
    rects = screen_rects(camera, invert(T_map_cam), prims)
    hits = cast(origin, dirs, prims, rects, MAX_DISTANCE)
    silhouette = _silhouettes(origin, dirs, prims, rects)

    rgb = np.zeros((h, w, 3))
    points = origin + hits.t[..., None] * dirs
    sky = hits.prim == NO_HIT
    points[sky] = np.nan
    elevation = dirs[..., 2] / np.linalg.norm(dirs, axis=-1)
    rgb[sky] = _sky(elevation[sky], dirs[sky], seed)

    g = hits.prim == GROUND
    gp = points[g]
    s, d = road.to_road(gp[:, 0], gp[:, 1])
    albedo, _ = ground_albedo(s, d, road.section, crossing_s, seed)
    rgb[g] = albedo * (lighting.ambient + lighting.diffuse * max(lighting.sun[2], 0.0))
    _shadows(rgb, g, gp, prims)

    for p in np.unique(hits.prim[hits.prim >= 0]):
        windows = rects[p]
        for r0, r1, c0, c1 in windows:
            mask = hits.prim[r0:r1, c0:c1] == p
            if not mask.any():
                continue
            world = points[r0:r1, c0:c1][mask]
            Rp, cp = prims.rotation[p], prims.centre[p]
            local = (world - cp) @ Rp
            n_local = local_normals(int(prims.kind[p]), local, prims.half[p])
            albedo = solid_albedo(
                int(prims.material[p]), local, n_local, prims.half[p], prims.colour[p], seed + int(p) * 31
            )
            n_map = n_local @ Rp.T
            light = lighting.ambient + lighting.diffuse * np.clip(n_map @ lighting.sun, 0.0, None)
            rgb[r0:r1, c0:c1][mask] = albedo * light[:, None]

    dist = hits.t * np.linalg.norm(dirs, axis=-1)
    haze = np.where(sky, 0.0, 1.0 - np.exp(-np.where(sky, 0.0, dist) / HAZE_M))
    rgb = rgb * (1 - haze[..., None]) + SKY_HORIZON * haze[..., None]
    owner = np.full((h, w), -1, np.int32)
    solid = hits.prim >= 0
    owner[solid] = prims.owner[hits.prim[solid]]
    return CameraFrame(
        rgb=np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8),
        depth=hits.t,
        owner=owner,
        points=points,
        sky=sky,
        silhouette=silhouette,
    )


def _sky(elevation: np.ndarray, dirs: np.ndarray, seed: int) -> np.ndarray:
    """A bright hazy sky with soft clouds, a function of direction only."""
    e = np.clip(elevation, 0.0, 1.0)
    base = SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) * np.sqrt(e)[:, None] * 1.4
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    cloud = noise(az * 8.0, e * 25.0, 1.0, seed + 101)
    cloud = np.clip((cloud - 0.45) * 2.5, 0, 1) * 0.35
    return np.clip(base * (1 - cloud[:, None]) + 0.93 * cloud[:, None], 0, 1)


def _silhouettes(origin, dirs, prims: Primitives, rects) -> dict[int, int]:
    """Pixels each agent's solids cover when nothing is in front of them (for KITTI's occlusion)."""
    masks: dict[int, np.ndarray] = {}
    for p, windows in enumerate(rects):
        agent = int(prims.owner[p])
        if agent < 0 or not windows:
            continue
        R, c = prims.rotation[p], prims.centre[p]
        o_local = R.T @ (origin - c)
        for r0, r1, c0, c1 in windows:
            hit = intersect(int(prims.kind[p]), o_local, dirs[r0:r1, c0:c1].reshape(-1, 3) @ R, prims.half[p])
            full = masks.setdefault(agent, np.zeros(dirs.shape[:2], dtype=bool))
            full[r0:r1, c0:c1] |= np.isfinite(hit).reshape(r1 - r0, c1 - c0)
    return {agent: int(m.sum()) for agent, m in masks.items()}


def _shadows(rgb: np.ndarray, ground_mask: np.ndarray, ground_points: np.ndarray, prims: Primitives) -> None:
    """Darken the road under each vehicle and person (the soft contact shadow KITTI's images show)."""
    owners = prims.owner
    agents = np.unique(owners[owners >= 0])
    if not len(agents):
        return
    rows, cols = np.nonzero(ground_mask)
    for agent in agents:
        members = np.flatnonzero(owners == agent)
        corners = prims.take(members).corners().reshape(-1, 3)
        lo, hi = corners[:, :2].min(axis=0) - 0.3, corners[:, :2].max(axis=0) + 0.3
        inside = (ground_points[:, 0] > lo[0]) & (ground_points[:, 0] < hi[0])
        inside &= (ground_points[:, 1] > lo[1]) & (ground_points[:, 1] < hi[1])
        if not inside.any():
            continue
        # distance to the footprint, in the footprint's own frame (the first solid's yaw)
        R = prims.rotation[members[0]]  # Rz(yaw) times a rotation about x at most: column 0 gives the yaw
        yaw = np.arctan2(R[1, 0], R[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        local_all = (corners[:, :2] - corners[:, :2].mean(axis=0)) @ np.array([[c, -s], [s, c]])
        ext = np.abs(local_all).max(axis=0)
        rel = (ground_points[inside, :2] - corners[:, :2].mean(axis=0)) @ np.array([[c, -s], [s, c]])
        outside = np.maximum(np.abs(rel) - ext, 0.0)
        dist = np.hypot(outside[:, 0], outside[:, 1])
        dark = 0.45 + 0.55 * np.clip(dist / 0.35, 0, 1)
        idx = np.flatnonzero(inside)
        rgb[rows[idx], cols[idx]] *= dark[:, None]
