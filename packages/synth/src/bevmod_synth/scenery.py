"""What stands still beside the road: buildings, trees, street lamps, signs and traffic lights."""

from __future__ import annotations

import numpy as np

from bevmod_core.geometry import rot_z
from bevmod_synth.objects import Material
from bevmod_synth.raycast import Kind, Primitives, solid
from bevmod_synth.road import Road
from bevmod_synth.traffic import Junction

_WALLS = np.array(
    [[0.85, 0.80, 0.70], [0.78, 0.70, 0.58], [0.66, 0.62, 0.58], [0.88, 0.86, 0.82], [0.70, 0.45, 0.35],
     [0.58, 0.55, 0.50], [0.80, 0.75, 0.60], [0.55, 0.40, 0.32]]
)  # fmt: skip
_METAL = (0.32, 0.33, 0.35)
CLEARANCE_M = 4.0  # nothing of the scenery hangs lower than this over the road
_BARK = (0.28, 0.21, 0.15)


def sample_scenery(
    rng: np.random.Generator, road: Road, junction: Junction | None, span: tuple[float, float]
) -> Primitives:
    """All static solids along the stretch ``span`` (s from, to) of the road, in the map frame."""
    parts: list[Primitives] = []
    for side in (1, -1):
        parts += _buildings(rng, road, side, junction, span)
        parts += _street_furniture(rng, road, side, junction, span)
    if junction is not None:
        for side, direction in ((-1, 1), (1, -1)):  # a light at each stop line, on the kerb of its traffic
            s = direction * (direction * junction.s - junction.stop_gap)
            parts += _traffic_light(road, s, side)
    return Primitives.concat(parts)


def _upright(road: Road, s: float, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and position of a frame standing on the road at (s, d), x along the road."""
    x, y, heading = road.place(s, d)
    return rot_z(float(heading[0])), np.array([x[0], y[0], 0.0])


def _buildings(
    rng: np.random.Generator, road: Road, side: int, junction: Junction | None, span: tuple[float, float]
) -> list[Primitives]:
    sec = road.section
    parts = []
    s = span[0] + float(rng.uniform(0, 10))
    while s < span[1]:
        width = float(rng.uniform(8.0, 30.0))
        curvature = float(road.curvature(s)[0])
        if curvature * side > 0:  # inside a bend a straight façade's ends reach towards the road: under 0.4 m
            width = min(width, max(6.0, np.sqrt(8.0 * 0.4 * (1.0 / abs(curvature) - sec.building_line))))
        depth = float(rng.uniform(9.0, 16.0))
        height = float(rng.choice([rng.uniform(6.0, 10.0), rng.uniform(10.0, 22.0)]))
        centre = s + width / 2
        if junction is None or abs(centre - junction.s) > 14.0 + width / 2:  # a side street at the crossing
            R, p = _upright(road, centre, side * (sec.building_line + depth / 2))
            colour = _WALLS[rng.integers(len(_WALLS))] * rng.uniform(0.85, 1.08)
            parts.append(
                solid(Kind.BOX, [0, 0, height / 2], [width / 2, depth / 2, height / 2], Material.WALL, colour).placed(
                    R, p
                )
            )
        s += width + float(rng.choice([0.0, rng.uniform(1.0, 8.0)], p=[0.55, 0.45]))
    return parts


def _street_furniture(
    rng: np.random.Generator, road: Road, side: int, junction: Junction | None, span: tuple[float, float]
) -> list[Primitives]:
    """Trees and lamps on a line by the kerb, a sign now and then; none on the crossing."""
    sec = road.section
    d = side * (sec.road_edge + sec.kerb + 0.5)
    parts: list[Primitives] = []
    trees = rng.random() < 0.6
    s = span[0] + float(rng.uniform(0, 10))
    lamp_every = float(rng.uniform(25.0, 40.0))
    next_lamp = s + float(rng.uniform(0, lamp_every))
    while s < span[1]:
        clear = junction is None or abs(s - junction.s) > 5.0
        if clear and trees and rng.random() < 0.8:
            parts += _tree(rng, road, s, d)
        if clear and s >= next_lamp:
            parts += _lamp(road, s + 1.5, d, side)
            next_lamp += lamp_every
        if clear and rng.random() < 0.06:
            parts += _sign(rng, road, s + 3.0, d)
        s += float(rng.uniform(7.0, 18.0))
    return parts


def _tree(rng: np.random.Generator, road: Road, s: float, d: float) -> list[Primitives]:
    R, p = _upright(road, s, d)
    trunk_h, trunk_r = float(rng.uniform(1.8, 3.2)), float(rng.uniform(0.12, 0.25))
    crown = np.array([rng.uniform(1.4, 2.8), rng.uniform(1.4, 2.8), rng.uniform(1.5, 3.0)])
    # street trees are pruned to clear traffic: the crown starts above the tallest truck
    crown_z = max(trunk_h + 0.7 * crown[2], CLEARANCE_M + crown[2])
    green = np.array([0.20, 0.38, 0.12]) * rng.uniform(0.7, 1.2) + rng.normal(0, 0.02, 3)
    return [
        solid(Kind.CYLINDER, [0, 0, crown_z / 2], [trunk_r, trunk_r, crown_z / 2], Material.BARK, _BARK).placed(R, p),
        solid(Kind.ELLIPSOID, [0, 0, crown_z], crown, Material.FOLIAGE, np.clip(green, 0, 1)).placed(R, p),
    ]


def _lamp(road: Road, s: float, d: float, side: int) -> list[Primitives]:
    R, p = _upright(road, s, d)
    height = 7.0
    arm = 1.6
    return [
        solid(Kind.CYLINDER, [0, 0, height / 2], [0.09, 0.09, height / 2], Material.METAL, _METAL).placed(R, p),
        solid(Kind.BOX, [0, -side * arm / 2, height], [0.06, arm / 2, 0.06], Material.METAL, _METAL).placed(R, p),
        solid(Kind.BOX, [0, -side * arm, height - 0.08], [0.25, 0.15, 0.08], Material.LAMP, (0.85, 0.85, 0.80)).placed(
            R, p
        ),
    ]


def _sign(rng: np.random.Generator, road: Road, s: float, d: float) -> list[Primitives]:
    R, p = _upright(road, s, d)
    face = [(0.10, 0.25, 0.65), (0.80, 0.10, 0.10), (0.95, 0.80, 0.10)][int(rng.integers(3))]
    return [
        solid(Kind.CYLINDER, [0, 0, 1.25], [0.04, 0.04, 1.25], Material.METAL, _METAL).placed(R, p),
        solid(Kind.BOX, [0, 0, 2.4], [0.03, 0.32, 0.32], Material.SIGN, face).placed(R, p),
    ]


def _traffic_light(road: Road, s: float, side: int) -> list[Primitives]:
    sec = road.section
    R, p = _upright(road, s, side * (sec.road_edge + sec.kerb + 0.4))
    return [
        solid(Kind.CYLINDER, [0, 0, 1.6], [0.07, 0.07, 1.6], Material.METAL, _METAL).placed(R, p),
        solid(Kind.BOX, [0, 0, 3.6], [0.15, 0.15, 0.45], Material.METAL, (0.08, 0.08, 0.08)).placed(R, p),
    ]
