"""Procedural textures: functions of a surface point, so a texture moves with its surface.

Noise is value noise over an integer hash (no trigonometry, no platform
dependence), so the same seed gives the same bytes everywhere. The ground is
textured in road coordinates (s, d); solids in their own frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevmod_synth.objects import Material
from bevmod_synth.road import CrossSection, Road

# A fixed table of uniform values (PCG64 is the same on every platform), indexed by a lattice hash.
_TABLE = np.random.default_rng(20110926).random(1 << 16)


_HX, _HY, _HSEED = 73856093, 19349663, 83492791  # the lattice hash's multipliers


def hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """A uniform value in [0, 1) per integer lattice point."""
    return _lookup(ix.astype(np.int64) * _HX, iy.astype(np.int64) * _HY, seed * _HSEED)


def _lookup(hx: np.ndarray, hy: np.ndarray, hseed: int) -> np.ndarray:
    """`hash01` from its products: a cell's neighbour is one multiplier more (int64 wraps alike either way)."""
    h = hx ^ hy ^ hseed
    h ^= h >> 15
    return _TABLE[h & 0xFFFF]


def noise(x: np.ndarray, y: np.ndarray, cell: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1) with features about ``cell`` metres across."""
    fx, fy = x / cell, y / cell
    ix, iy = np.floor(fx), np.floor(fy)
    tx, ty = fx - ix, fy - iy
    tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    # the four corners' hashes from one cast and product per axis (the same values as hash01 of each corner)
    hx0, hy0 = ix.astype(np.int64) * _HX, iy.astype(np.int64) * _HY
    hx1, hy1, hseed = hx0 + _HX, hy0 + _HY, seed * _HSEED
    v00, v10 = _lookup(hx0, hy0, hseed), _lookup(hx1, hy0, hseed)
    v01, v11 = _lookup(hx0, hy1, hseed), _lookup(hx1, hy1, hseed)
    return (v00 * (1 - tx) + v10 * tx) * (1 - ty) + (v01 * (1 - tx) + v11 * tx) * ty


def fbm(x: np.ndarray, y: np.ndarray, cell: float, seed: int, octaves: int = 3) -> np.ndarray:
    """Sum of noise octaves, in [0, 1)."""
    total, weight, norm = np.zeros_like(x), 1.0, 0.0
    for i in range(octaves):
        total += weight * noise(x, y, cell / 2**i, seed + 7919 * i)
        norm += weight
        weight *= 0.5
    return total / norm


def _grey(v: np.ndarray) -> np.ndarray:
    return np.repeat(v[:, None], 3, axis=1)


# --- the ground ------------------------------------------------------------------

ASPHALT = np.array([0.33, 0.33, 0.34])
MARKING = np.array([0.86, 0.86, 0.84])
KERB = np.array([0.62, 0.61, 0.58])
PAVEMENT = np.array([0.56, 0.54, 0.51])
GRASS = np.array([0.28, 0.38, 0.17])
BIKE_LANE = np.array([0.50, 0.27, 0.24])


@dataclass(frozen=True)
class Ground:
    """The road surface: the road's cross-section everywhere, and where its zebra crossing is (if any)."""

    road: Road
    crossing_s: float | None

    def albedo(self, x: np.ndarray, y: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """RGB albedo and Velodyne reflectance of the ground at map points (x, y)."""
        s, d = self.road.to_road(x, y)
        return ground_albedo(s, d, self.road.section, self.crossing_s, seed)

    def reflectance(self, x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
        """`albedo`'s reflectance alone, the same values, without the colour's textures (the Velodyne's need)."""
        s, d = self.road.to_road(x, y)
        zones = _Zones.of(s, d, self.road.section, self.crossing_s)
        grain = fbm(s[zones.asphalt], d[zones.asphalt], 0.6, seed, 3)  # where no zone sets its own value
        return zones.reflectance(grain)


@dataclass(frozen=True)
class _Zones:
    """Where each kind of ground surface is, for points at road coordinates (s, d)."""

    bike: np.ndarray
    kerb: np.ndarray
    pave: np.ndarray
    green: np.ndarray
    paint: np.ndarray

    @classmethod
    def of(cls, s: np.ndarray, d: np.ndarray, sec: CrossSection, crossing_s: float | None) -> _Zones:
        a = np.abs(d)
        no_bike = np.zeros(len(a), dtype=bool)
        return cls(
            bike=(a > sec.lanes_edge) & (a <= sec.bike_edge) if sec.bike_lane > 0 else no_bike,
            kerb=(a > sec.road_edge) & (a <= sec.road_edge + sec.kerb),
            pave=(a > sec.road_edge + sec.kerb) & (a <= sec.pavement_edge),
            green=a > sec.pavement_edge,
            paint=_markings(s, d, sec, crossing_s),
        )

    @property
    def asphalt(self) -> np.ndarray:
        """Points whose reflectance comes from the asphalt's grain (the bike lane's included)."""
        return ~(self.kerb | self.pave | self.green | self.paint)

    def reflectance(self, asphalt_grain: np.ndarray) -> np.ndarray:
        """Velodyne reflectance, given the grain at the `asphalt` points."""
        reflect = np.empty(len(self.kerb))
        reflect[self.asphalt] = 0.12 + 0.08 * asphalt_grain
        reflect[self.kerb] = 0.3
        reflect[self.pave] = 0.25
        reflect[self.green] = 0.35
        reflect[self.paint] = 0.7
        return reflect


def ground_albedo(
    s: np.ndarray, d: np.ndarray, sec: CrossSection, crossing_s: float | None, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """RGB albedo and Velodyne reflectance of the ground at road coordinates (s, d)."""
    zones = _Zones.of(s, d, sec, crossing_s)
    grain = fbm(s, d, 0.6, seed, 3)
    fine = noise(s, d, 0.07, seed + 11)
    colour = ASPHALT * (0.82 + 0.25 * grain + 0.10 * fine)[:, None]
    colour *= (0.94 + 0.1 * noise(s, d, 7.0, seed + 5))[:, None]  # patches of newer and older asphalt
    colour[zones.bike] = BIKE_LANE * (0.85 + 0.25 * grain[zones.bike])[:, None]
    colour[zones.kerb] = KERB * (0.85 + 0.2 * fine[zones.kerb])[:, None]
    # 30 cm slabs with darker joints
    joint = (np.mod(s, 0.3) < 0.015) | (np.mod(d, 0.3) < 0.015)
    slab = PAVEMENT * (0.88 + 0.18 * hash01(np.floor(s / 0.3), np.floor(d / 0.3), seed + 3) + 0.06 * fine)[:, None]
    slab[joint] *= 0.75
    colour[zones.pave] = slab[zones.pave]
    green = zones.green
    colour[green] = GRASS * (0.7 + 0.5 * fbm(s[green], d[green], 0.4, seed + 9, 2))[:, None]
    colour[zones.paint] = MARKING * (0.9 + 0.1 * fine[zones.paint])[:, None]
    return colour, zones.reflectance(grain[zones.asphalt])


def _markings(s: np.ndarray, d: np.ndarray, sec: CrossSection, crossing_s: float | None) -> np.ndarray:
    """Where the road is painted white: centre line, lane lines, edge lines, zebra and stop lines."""
    half = 0.06
    a = np.abs(d)
    dashed = np.mod(s, 9.0) < 3.0
    centre = a < half if sec.lanes > 1 else (a < half) & dashed
    paint = centre
    for lane in range(1, sec.lanes):
        paint |= (np.abs(a - lane * sec.lane_width) < half) & dashed
    if sec.bike_lane > 0 or sec.parking > 0:
        paint |= np.abs(a - sec.lanes_edge) < half
    if crossing_s is not None:
        on_road = a < sec.bike_edge
        zebra = (np.abs(s - crossing_s) < 2.0) & (np.mod(d, 1.0) < 0.5) & on_road
        stop = (np.abs(np.abs(s - crossing_s) - 3.5 - 0.15) < 0.15) & (a < sec.lanes_edge)
        stop &= np.where(s < crossing_s, d < 0, d > 0)  # each direction's line on its own side
        paint |= zebra | stop
    return paint


# --- solids ------------------------------------------------------------------------

_GLASS = np.array([0.10, 0.12, 0.15])
_HAIR = np.array([0.12, 0.08, 0.05])


def solid_albedo(
    material: int, p: np.ndarray, n: np.ndarray, half: np.ndarray, base: np.ndarray, seed: int
) -> np.ndarray:
    """RGB albedo of one solid at local surface points ``p`` with local normals ``n`` (N, 3)."""
    colour = np.repeat(base[None], len(p), axis=0)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    side = np.abs(n[:, 2]) < 0.5
    if material == Material.WALL:
        return _facade(x, y, z, n, half, colour, seed)
    if material in (Material.BODY, Material.CARGO, Material.CABIN):
        return _vehicle(material, x, y, z, n, half, colour, seed)
    if material == Material.TYRE:
        r = np.hypot(x, y) / half[0]
        rim = (np.abs(n[:, 2]) > 0.5) & (r < 0.6)
        colour[rim] = [0.55, 0.56, 0.58]
        return colour
    if material == Material.SKIN:
        hair = z > 0.15 * half[2]
        colour[hair] = _HAIR * (0.8 + 0.4 * hash01(np.array([seed]), np.array([1]), 3)[0])
        return colour
    if material in (Material.CLOTH, Material.METAL):
        return colour * (0.9 + 0.15 * noise(x + z, y - z, 0.05, seed))[:, None]
    if material == Material.BARK:
        return colour * (0.75 + 0.4 * noise(np.arctan2(y, x) * 3, z, 0.15, seed))[:, None]
    if material == Material.FOLIAGE:
        clumps = fbm(x + 0.3 * z, y - 0.3 * z, 0.5, seed, 3)
        shade = 0.55 + 0.45 * (z / half[2] + 1) / 2
        return colour * ((0.55 + 0.8 * clumps) * shade)[:, None]
    if material == Material.SIGN:
        face = side & (np.abs(n[:, 0]) > 0.5)
        border = face & ((np.abs(y) > 0.8 * half[1]) | (np.abs(z) > 0.8 * half[2]))
        colour[border] = [0.9, 0.9, 0.9]
        return colour
    return colour


def _facade(x, y, z, n, half, colour, seed) -> np.ndarray:
    """A plastered wall with rows of windows on every vertical face; a dark roof."""
    along = np.where(np.abs(n[:, 0]) > 0.5, y, x)
    height = z + half[2]
    storey, bay = 3.0, 2.6
    floor = np.floor(height / storey)
    column = np.floor((along + 1000.0) / bay)
    in_floor = np.mod(height, storey)
    in_bay = np.mod(along + 1000.0, bay)
    plaster = 0.88 + 0.12 * fbm(along, height, 1.2, seed, 2) + 0.04 * noise(along, height, 0.08, seed + 1)
    colour = colour * plaster[:, None]
    colour *= (0.8 + 0.2 * np.clip(height / 1.5, 0, 1))[:, None]  # darker plinth
    window = (in_floor > 0.9) & (in_floor < 2.3) & (in_bay > 0.6) & (in_bay < 1.95) & (np.abs(n[:, 2]) < 0.5)
    window &= height < 2 * half[2] - 0.6
    lit = hash01(floor, column, seed + 2)
    glass = _GLASS[None] * (0.8 + 1.6 * lit[:, None]) + 0.08 * (in_floor[:, None] - 0.9)
    colour[window] = glass[window]
    frame = window & ((in_floor < 0.97) | (in_floor > 2.23) | (in_bay < 0.67) | (in_bay > 1.88))
    colour[frame] = [0.85, 0.85, 0.82]
    roof = n[:, 2] > 0.5
    colour[roof] = [0.30, 0.24, 0.22]
    return colour


def _vehicle(material, x, y, z, n, half, colour, seed) -> np.ndarray:
    """Paint with a sheen on top; glass, lights and plates where a vehicle has them."""
    hx, hy, hz = half
    front, back = n[:, 0] > 0.5, n[:, 0] < -0.5
    lateral = np.abs(n[:, 1]) > 0.5
    top = n[:, 2] > 0.5
    colour = colour * (0.95 + 0.06 * noise(x, y + z, 0.4, seed))[:, None]
    colour[top] = np.clip(colour[top] * 1.12 + 0.04, 0, 1)
    zr = (z + hz) / (2 * hz)  # 0 at the solid's bottom, 1 at its top
    if material == Material.CABIN:
        pillar = 0.12
        glass = (front | back) & (np.abs(y) < hy - pillar) & (zr < 0.9)
        glass |= lateral & (np.abs(x) < hx - pillar) & (zr < 0.88) & (np.abs(np.mod(x + hx, hx) - hx / 2) > 0.05)
        colour[glass] = _GLASS + 0.25 * zr[glass, None] * np.array([0.6, 0.7, 0.8])
        return colour
    if material == Material.CARGO:
        screen = front & (zr > 0.55) & (zr < 0.93) & (np.abs(y) < hy - 0.1)
        windows = lateral & (x > hx - 1.3) & (x < hx - 0.2) & (zr > 0.55) & (zr < 0.9)
        colour[screen | windows] = _GLASS + 0.2 * zr[screen | windows, None]
        seams = lateral & (np.abs(np.mod(x + hx, 1.4) - 0.7) < 0.01)
        colour[seams] *= 0.6
        lights_z = (zr > 0.05) & (zr < 0.2)
    else:
        lights_z = (zr > 0.55) & (zr < 0.85)
        colour[lateral & (np.abs(zr - 0.5) < 0.02)] *= 0.7  # the door line
    corners = np.abs(y) > hy - 0.35
    colour[front & lights_z & corners] = [0.95, 0.95, 0.88]
    colour[back & lights_z & corners] = [0.75, 0.06, 0.05]
    plate = (front | back) & (np.abs(y) < 0.26) & (zr > 0.25) & (zr < 0.45)
    colour[plate] = [0.92, 0.92, 0.90]
    colour[n[:, 2] < -0.5] *= 0.3
    return colour
