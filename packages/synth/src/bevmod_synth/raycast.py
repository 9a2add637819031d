"""Ray casting against analytic solids: the ground plane, boxes, cylinders and ellipsoids.

Each solid is a `Primitive` kind with a pose (rotation and centre, local to
map) and half extents in its own frame: a box's half sizes, a cylinder's
(radius, radius, half height) about its local z axis, an ellipsoid's radii.
Rays are a grid (rows, cols) from one origin; a sensor says which rectangle
of the grid each solid can cover, so each solid is only tested where it can
be seen. The result is, per ray, the distance to the nearest hit along the
(unnormalised) direction and which solid it was.
"""

from __future__ import annotations

import enum
import itertools
from dataclasses import dataclass

import numpy as np

NO_HIT = -1  # sky: nothing along the ray
GROUND = -2  # the road surface, z = 0 in the map frame


class Kind(enum.IntEnum):
    BOX = 0
    CYLINDER = 1
    ELLIPSOID = 2


@dataclass
class Primitives:
    """Solids as arrays: one row per solid."""

    kind: np.ndarray  # (P,) Kind
    rotation: np.ndarray  # (P, 3, 3) local -> map
    centre: np.ndarray  # (P, 3) map
    half: np.ndarray  # (P, 3) half extents in the local frame
    material: np.ndarray  # (P,) int, see render.Material
    colour: np.ndarray  # (P, 3) base RGB in 0..1
    owner: np.ndarray  # (P,) agent index, -1 for scenery

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def empty(cls) -> Primitives:
        return cls(
            np.zeros(0, np.int8),
            np.zeros((0, 3, 3)),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros(0, np.int16),
            np.zeros((0, 3)),
            np.zeros(0, np.int32),
        )

    @classmethod
    def concat(cls, parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)] or [cls.empty()]
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))

    def take(self, index: np.ndarray) -> Primitives:
        return Primitives(*(getattr(self, f)[index] for f in _FIELDS))

    def placed(self, rotation: np.ndarray, translation: np.ndarray, owner: int | None = None) -> Primitives:
        """These solids moved by a rigid transform (from their object's frame to the map)."""
        return Primitives(
            self.kind,
            np.einsum("ij,pjk->pik", rotation, self.rotation),
            self.centre @ rotation.T + translation,
            self.half,
            self.material,
            self.colour,
            self.owner if owner is None else np.full(len(self), owner, np.int32),
        )

    def corners(self) -> np.ndarray:
        """(P, 8, 3) corners of each solid's bounding box in the map frame."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = signs[None] * self.half[:, None, :]
        return np.einsum("pij,pkj->pki", self.rotation, local) + self.centre[:, None, :]


_FIELDS = ("kind", "rotation", "centre", "half", "material", "colour", "owner")


def rotate(v: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``v @ M.T`` for many vectors ``v`` (..., 3): einsum, as BLAS threads stall on tall, thin products."""
    return np.einsum("...j,ij->...i", v, M)


def dot(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``v @ w`` for many vectors ``v`` (..., 3) and one ``w`` (3,), without BLAS."""
    return np.einsum("...j,j->...", v, w)


def solid(kind: Kind, centre, half, material: int, colour, rotation: np.ndarray | None = None) -> Primitives:
    """One solid, in whatever frame its caller builds in."""
    return Primitives(
        np.array([kind], np.int8),
        (np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64))[None],
        np.asarray(centre, dtype=np.float64)[None],
        np.asarray(half, dtype=np.float64)[None],
        np.array([material], np.int16),
        np.asarray(colour, dtype=np.float64)[None],
        np.array([-1], np.int32),
    )


def intersect(kind: int, origin: np.ndarray, dirs: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Entry distance of rays (local frame, origin (3,), dirs (N, 3)) into one solid; inf where missed."""
    if kind == Kind.BOX:
        return _box(origin, dirs, half)
    if kind == Kind.CYLINDER:
        return _cylinder(origin, dirs, half)
    return _ellipsoid(origin, dirs, half)


def _box(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> np.ndarray:
    # slabs one axis at a time: a max over the columns of (N, 3) is much slower than over three arrays, same values
    near, far = _slab(o, d, half, 0)
    for k in (1, 2):
        lo, hi = _slab(o, d, half, k)
        near, far = np.maximum(near, lo), np.minimum(far, hi)
    return np.where((far >= near) & (near > 0), near, np.inf)


def _slab(o: np.ndarray, d: np.ndarray, half: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit distances of the rays through the box's slab on axis ``k``."""
    dk = d[:, k]
    # a ray parallel to a slab gets a huge finite slope instead of inf, so no nan appears
    inv = 1.0 / np.where(np.abs(dk) < 1e-12, 1e-12, dk)
    t1 = (-half[k] - o[k]) * inv
    t2 = (half[k] - o[k]) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _cylinder(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> np.ndarray:
    r, hz = half[0], half[2]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    a = dx * dx + dy * dy
    b = 2 * (o[0] * dx + o[1] * dy)
    c = o[0] ** 2 + o[1] ** 2 - r * r
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        z = o[2] + t_side * dz
        side = np.where((disc >= 0) & (a > 0) & (t_side > 0) & (np.abs(z) <= hz), t_side, np.inf)
        # the cap facing the ray's origin
        cap_z = np.where(o[2] > 0, hz, -hz)
        t_cap = (cap_z - o[2]) / dz
        x, y = o[0] + t_cap * dx, o[1] + t_cap * dy
    cap = np.where((t_cap > 0) & (x * x + y * y <= r * r) & (abs(o[2]) > hz), t_cap, np.inf)
    return np.minimum(side, cap)


def _ellipsoid(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> np.ndarray:
    os, ds = o / half, d / half
    a = np.einsum("ij,ij->i", ds, ds)
    b = 2 * dot(ds, os)
    c = float(os @ os) - 1.0
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def local_normals(kind: int, p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Outward normals (local frame) at local surface points ``p`` (N, 3) of solids of half extents ``half``.

    ``half`` is one solid's (3,) or each point's own (N, 3).
    """
    if kind == Kind.BOX:
        rel = np.abs(p) / half
        axis = np.argmax(rel, axis=1)
        n = np.zeros_like(p)
        n[np.arange(len(p)), axis] = np.sign(p[np.arange(len(p)), axis])
        return n
    if kind == Kind.CYLINDER:
        on_cap = np.abs(np.abs(p[:, 2]) - half[..., 2]) < 1e-6 * np.maximum(half[..., 2], 1.0) + 1e-7
        n = np.stack([p[:, 0], p[:, 1], np.zeros(len(p))], axis=1)
        n[on_cap] = [0.0, 0.0, 1.0]
        n[on_cap, 2] = np.sign(p[on_cap, 2])
        return n / np.linalg.norm(n, axis=1, keepdims=True)
    n = p / half**2
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@dataclass
class Hits:
    """Per ray of a (rows, cols) grid: distance along the direction, the solid hit (or NO_HIT / GROUND)."""

    t: np.ndarray  # (rows, cols) float64, inf where nothing
    prim: np.ndarray  # (rows, cols) int32
    coverage: dict[int, int]  # owner -> rays its solids meet, whatever is in front (for occlusion)


def cast(
    origin: np.ndarray,
    dirs: np.ndarray,
    prims: Primitives,
    rects: list[list[tuple[int, int, int, int]]],
    max_reach: np.ndarray,
) -> Hits:
    """Cast a grid of rays (``dirs`` (rows, cols, 3), map frame) from ``origin``.

    ``rects[p]`` lists the (row0, row1, col0, col1) windows where solid ``p`` may be seen;
    ``max_reach`` (rows, cols) is the farthest ground hit kept, in units of each ray's direction.
    """
    # the ground plane z = 0, seen from above
    dz = dirs[..., 2]
    with np.errstate(divide="ignore"):
        t = np.where(dz < 0, -origin[2] / dz, np.inf)
    ground = t < max_reach
    t[~ground] = np.inf
    prim = np.where(ground, GROUND, NO_HIT).astype(np.int32)
    # each owner's coverage is kept only over the union of its solids' windows
    spans: dict[int, list[int]] = {}
    for p, windows in enumerate(rects):
        owner = int(prims.owner[p])
        for r0, r1, c0, c1 in windows if owner >= 0 else []:
            b = spans.setdefault(owner, [r0, r1, c0, c1])
            b[:] = [min(b[0], r0), max(b[1], r1), min(b[2], c0), max(b[3], c1)]
    covered = {owner: np.zeros((b[1] - b[0], b[3] - b[2]), dtype=bool) for owner, b in spans.items()}
    for p, windows in enumerate(rects):
        R, c, half, kind = prims.rotation[p], prims.centre[p], prims.half[p], int(prims.kind[p])
        owner = int(prims.owner[p])
        o_local = R.T @ (origin - c)
        for r0, r1, c0, c1 in windows:
            sub = dirs[r0:r1, c0:c1].reshape(-1, 3)
            hit = intersect(kind, o_local, rotate(sub, R.T), half).reshape(r1 - r0, c1 - c0)
            window_t = t[r0:r1, c0:c1]
            closer = hit < window_t
            window_t[closer] = hit[closer]
            prim[r0:r1, c0:c1][closer] = p
            if owner >= 0:
                b = spans[owner]
                covered[owner][r0 - b[0] : r1 - b[0], c0 - b[2] : c1 - b[2]] |= np.isfinite(hit)
    return Hits(t, prim, {owner: int(m.sum()) for owner, m in covered.items()})


def groups(labels: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(label, flat indices) for each distinct value of an integer array, in increasing order."""
    flat = labels.ravel()
    order = np.argsort(flat.astype(np.int16) if flat.max(initial=0) < 32767 else flat, kind="stable")
    ordered = flat[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ordered)) + 1, [len(ordered)]])
    return [(int(ordered[a]), order[a:b]) for a, b in itertools.pairwise(starts) if b > a]
