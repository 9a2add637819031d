"""Camera 2: one ray per pixel through ``P``, so what is drawn projects exactly where ``P`` says.

A pixel (u, v) (integer coordinates at pixel centres, as OpenCV and the
devkit use) sees along ``M⁻¹ (u, v, 1)`` from the camera centre ``-M⁻¹ p₄``,
where ``P = [M | p₄]`` is the projection of rectified camera-2 points at the
image size. The distance along that ray is the projective depth (the third
row of ``P``), which is what the depth buffer holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bevmod_core.geometry import invert
from bevmod_synth.raycast import GROUND, NO_HIT, Kind, Primitives, cast, dot, groups, local_normals, rotate, solid
from bevmod_synth.textures import Ground, noise, solid_albedo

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
        h = rotate(points_cam, self.P[:, :3]) + self.P[:, 3]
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
    z = corners[..., 2]
    hom = corners @ camera.P[:, :3].T + camera.P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = hom[..., :2] / hom[..., 2:3]
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    straddles = (z.min(axis=1) < NEAR) & (z.max(axis=1) >= NEAR)
    for p in np.flatnonzero(straddles):  # boxes cut by the near plane: project the cut instead
        clipped, _ = camera.project(_clip_to_near(corners[p]))
        lo[p], hi[p] = clipped.min(axis=0), clipped.max(axis=0)
    visible = (z.max(axis=1) >= NEAR) & (z.min(axis=1) <= MAX_DISTANCE)
    c0 = np.clip(np.floor(lo[:, 0]) - 1, 0, w)
    c1 = np.clip(np.ceil(hi[:, 0]) + 2, 0, w)
    r0 = np.clip(np.floor(lo[:, 1]) - 1, 0, h)
    r1 = np.clip(np.ceil(hi[:, 1]) + 2, 0, h)
    visible &= (c0 < c1) & (r0 < r1)
    return [[(int(r0[p]), int(r1[p]), int(c0[p]), int(c1[p]))] if visible[p] else [] for p in range(len(corners))]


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
    ground: Ground,
    lighting: Lighting,
    seed: int,
    rays: Rays | None = None,
) -> CameraFrame:
    """Ray-cast and shade one frame."""
    w, h = camera.size
    rays = rays or Rays.of(camera)
    R = T_map_cam[:3, :3]
    dirs = rotate(rays.dirs, R)
    origin = R @ camera.centre + T_map_cam[:3, 3]
    rects = screen_rects(camera, invert(T_map_cam), prims)
    hits = cast(origin, dirs, prims, rects, MAX_DISTANCE / rays.norms)
    flat_dirs = dirs.reshape(-1, 3)
    t = hits.t.ravel()
    rgb = np.empty((h * w, 3))
    points = np.full((h * w, 3), np.nan)
    ambient_ground = lighting.ambient + lighting.diffuse * max(lighting.sun[2], 0.0)
    for label, idx in groups(hits.prim):
        if label == NO_HIT:
            rgb[idx] = _sky(flat_dirs[idx], seed)
            continue
        world = origin + t[idx, None] * flat_dirs[idx]
        points[idx] = world
        if label == GROUND:
            albedo, _ = ground.albedo(world[:, 0], world[:, 1], seed)
            rgb[idx] = albedo * ambient_ground
            continue
        Rp, cp = prims.rotation[label], prims.centre[label]
        local = rotate(world - cp, Rp.T)
        n_local = local_normals(int(prims.kind[label]), local, prims.half[label])
        texture_seed = seed + label * 31
        albedo = solid_albedo(
            int(prims.material[label]), local, n_local, prims.half[label], prims.colour[label], texture_seed
        )
        light = lighting.ambient + lighting.diffuse * np.clip(dot(n_local, Rp.T @ lighting.sun), 0.0, None)
        rgb[idx] = albedo * light[:, None]
    on_ground = hits.prim == GROUND
    _sun_shadows(rgb.reshape(h, w, 3), points.reshape(h, w, 3), on_ground, camera, T_map_cam, prims, lighting)
    _contact_shadows(rgb.reshape(h, w, 3), points.reshape(h, w, 3), on_ground, camera, T_map_cam, prims)
    solid_hit = np.isfinite(t)
    haze = np.zeros(h * w)
    haze[solid_hit] = 1.0 - np.exp(-t[solid_hit] * rays.norms.ravel()[solid_hit] / HAZE_M)
    rgb += (SKY_HORIZON[None] - rgb) * haze[:, None]
    owner = np.full(h * w, -1, np.int32)
    on_solid = hits.prim.ravel() >= 0
    owner[on_solid] = prims.owner[hits.prim.ravel()[on_solid]]
    return CameraFrame(
        rgb=np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8).reshape(h, w, 3),
        depth=hits.t,
        owner=owner.reshape(h, w),
        points=points.reshape(h, w, 3),
        sky=hits.prim == NO_HIT,
        silhouette=hits.coverage,
    )


@dataclass(frozen=True)
class Rays:
    """A camera's pixel rays in its own frame, computed once per camera."""

    dirs: np.ndarray  # (H, W, 3)
    norms: np.ndarray  # (H, W)

    @classmethod
    def of(cls, camera: Camera) -> Rays:
        dirs = camera.ray_directions()
        return cls(dirs, np.linalg.norm(dirs, axis=-1))


def _sky(dirs: np.ndarray, seed: int) -> np.ndarray:
    """A bright hazy sky with soft clouds, a function of direction only."""
    e = np.clip(dirs[:, 2] / np.linalg.norm(dirs, axis=1), 0.0, 1.0)
    base = SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) * np.sqrt(e)[:, None] * 1.4
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    cloud = noise(az * 8.0, e * 25.0, 1.0, seed + 101)
    cloud = np.clip((cloud - 0.45) * 2.5, 0, 1) * 0.35
    return np.clip(base * (1 - cloud[:, None]) + 0.93 * cloud[:, None], 0, 1)


def _sun_shadows(
    rgb: np.ndarray,
    points: np.ndarray,
    ground: np.ndarray,
    camera: Camera,
    T_map_cam: np.ndarray,
    prims: Primitives,
    lighting: Lighting,
) -> None:
    """Darken the road where a solid stands between it and the sun (to ambient light only).

    A convex solid's shadow on the plane z = 0 is the convex hull of its corners
    slid along the sun's direction onto the plane; solids' bounding boxes stand in
    for them (tree crowns cast box-like shadows). Shadows fall on the road only.
    """
    sun = lighting.sun
    if sun[2] < 0.05:
        return
    factor = lighting.ambient / (lighting.ambient + lighting.diffuse * sun[2])
    corners = prims.corners()
    flat = corners[..., :2] - corners[..., 2:3] / sun[2] * sun[:2]
    lo, hi = flat.min(axis=1), flat.max(axis=1)
    tall = corners[..., 2].max(axis=1) > 0.3
    footprints = Primitives(
        kind=np.zeros(len(prims), np.int8),
        rotation=np.broadcast_to(np.eye(3), (len(prims), 3, 3)),
        centre=np.c_[(lo + hi) / 2, np.full(len(prims), 0.01)],
        half=np.c_[(hi - lo) / 2, np.full(len(prims), 0.01)],
        material=prims.material,
        colour=prims.colour,
        owner=prims.owner,
    )
    # the ground plane maps to the image by a homography, so each shadow is a convex polygon there too
    T_cam_map = invert(T_map_cam)
    shade = np.zeros(ground.shape, dtype=np.uint8)
    for p, windows in enumerate(screen_rects(camera, T_cam_map, footprints)):
        if not (tall[p] and windows):
            continue
        hull = cv2.convexHull(flat[p].astype(np.float32)).reshape(-1, 2).astype(np.float64)
        on_road = np.concatenate([hull, np.zeros((len(hull), 1))], axis=1)
        polygon = _clip_polygon_to_near(rotate(on_road, T_cam_map[:3, :3]) + T_cam_map[:3, 3])
        if len(polygon) >= 3:
            uv, _ = camera.project(polygon)
            cv2.fillConvexPoly(shade, np.round(uv * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    rgb[(shade > 0) & ground] *= factor


def _clip_polygon_to_near(polygon: np.ndarray) -> np.ndarray:
    """The part of a convex polygon (camera frame, (N, 3) in order) in front of the near plane."""
    if (polygon[:, 2] >= NEAR).all():  # most shadows: nothing to cut
        return polygon
    out = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        if a[2] >= NEAR:
            out.append(a)
        if (a[2] - NEAR) * (b[2] - NEAR) < 0:
            out.append(a + (NEAR - a[2]) / (b[2] - a[2]) * (b - a))
    return np.array(out).reshape(-1, 3)


def sensor_noise(rgb: np.ndarray, seed: tuple[int, ...]) -> np.ndarray:
    """The image as a camera records it: a little optical blur (which also tames the one-ray-per-pixel
    aliasing) and about 1.2 grey levels of read noise, the same for the same seed."""
    rng = np.random.default_rng(np.random.SeedSequence(list(seed)))
    soft = cv2.GaussianBlur(rgb.astype(np.float32), (3, 3), 0.5)
    noisy = soft + rng.normal(0.0, 1.2, rgb.shape).astype(np.float32)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def _contact_shadows(
    rgb: np.ndarray, points: np.ndarray, ground: np.ndarray, camera: Camera, T_map_cam: np.ndarray, prims: Primitives
) -> None:
    """Darken the road under each road user, fading out 0.35 m beyond its footprint (as in KITTI's images)."""
    margin = 0.35
    T_cam_map = invert(T_map_cam)
    owners = prims.owner
    for agent in np.unique(owners[owners >= 0]):
        members = np.flatnonzero(owners == agent)
        corners = prims.take(members).corners()[:, :, :2].reshape(-1, 2)
        # the footprint in the agent's frame: the first solid's rotation is its yaw (times a turn about x at most)
        R = prims.rotation[members[0]]
        to_local = np.array([[R[0, 0], -R[1, 0]], [R[1, 0], R[0, 0]]]) / np.hypot(R[0, 0], R[1, 0])
        centre = corners.mean(axis=0)
        extent = np.abs((corners - centre) @ to_local).max(axis=0)
        ring = (extent + margin) * np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]])
        ring_map = np.c_[ring @ to_local.T + centre, np.zeros(4)]
        rect = screen_rects(camera, T_cam_map, _box_around(ring_map))[0]
        for r0, r1, c0, c1 in rect:
            window = ground[r0:r1, c0:c1]
            if not window.any():
                continue
            rel = (points[r0:r1, c0:c1][window][:, :2] - centre) @ to_local
            outside = np.hypot(*np.maximum(np.abs(rel) - extent, 0.0).T)
            rgb[r0:r1, c0:c1][window] *= (0.45 + 0.55 * np.clip(outside / margin, 0, 1))[:, None]


def _box_around(points: np.ndarray) -> Primitives:
    """An axis-aligned box (map frame) around points, only for its screen window."""
    lo, hi = points.min(axis=0), points.max(axis=0) + np.array([0.0, 0.0, 0.05])
    return solid(Kind.BOX, (lo + hi) / 2, (hi - lo) / 2, 0, (0, 0, 0))
