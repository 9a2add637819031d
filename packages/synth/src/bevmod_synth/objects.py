"""The road users: sizes like KITTI's tracklets, colours, and the solids each class is built from.

Every object is built in its own frame (x forward, y left, z up, origin at the
centre of the bottom face, as KITTI's tracklets define it) and fits inside its
box of size (l, w, h). Parked and moving objects are drawn from this one
distribution, so appearance says nothing about motion.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from bevmod_core.geometry import rot_x
from bevmod_synth.raycast import Kind, Primitives, solid


class Material(enum.IntEnum):
    """How a surface is textured and how strongly it returns the laser."""

    WALL = 0
    BODY = 1  # vehicle paint
    CABIN = 2  # a car's glasshouse: windows with pillars in the body colour
    TYRE = 3
    CARGO = 4  # a van's or truck's box: paint with panel seams and windows at the front
    CLOTH = 5
    SKIN = 6
    METAL = 7
    BARK = 8
    FOLIAGE = 9
    SIGN = 10
    LAMP = 11


# Velodyne reflectance (0..1) per material, about what KITTI's scans show.
REFLECTANCE = {
    Material.WALL: 0.30,
    Material.BODY: 0.25,
    Material.CABIN: 0.12,
    Material.TYRE: 0.05,
    Material.CARGO: 0.30,
    Material.CLOTH: 0.25,
    Material.SKIN: 0.30,
    Material.METAL: 0.35,
    Material.BARK: 0.30,
    Material.FOLIAGE: 0.40,
    Material.SIGN: 0.90,
    Material.LAMP: 0.50,
}

VEHICLE_TYPES = ("Car", "Van", "Truck")
_VEHICLE_MIX = (0.80, 0.13, 0.07)

# Car paint as registered in Germany: white, black, grey, silver, blue, red, others.
_PAINT = np.array(
    [[0.92, 0.92, 0.90], [0.06, 0.06, 0.07], [0.38, 0.39, 0.41], [0.68, 0.69, 0.71], [0.10, 0.18, 0.42],
     [0.62, 0.07, 0.06], [0.12, 0.30, 0.16], [0.85, 0.72, 0.18], [0.42, 0.28, 0.18]]
)  # fmt: skip
_PAINT_P = np.array([0.20, 0.20, 0.19, 0.15, 0.10, 0.07, 0.04, 0.02, 0.03])
_CLOTH = np.array(
    [[0.08, 0.08, 0.09], [0.16, 0.20, 0.32], [0.45, 0.45, 0.46], [0.75, 0.74, 0.70], [0.55, 0.12, 0.10],
     [0.20, 0.35, 0.22], [0.60, 0.48, 0.30], [0.85, 0.85, 0.82], [0.30, 0.18, 0.35]]
)  # fmt: skip
_TROUSERS = np.array([[0.10, 0.12, 0.20], [0.07, 0.07, 0.08], [0.30, 0.30, 0.32], [0.55, 0.48, 0.35]])
_SKIN = np.array([[0.87, 0.70, 0.58], [0.74, 0.55, 0.42], [0.52, 0.36, 0.26], [0.34, 0.23, 0.17]])
_TYRE = (0.05, 0.05, 0.05)


@dataclass(frozen=True)
class ObjectModel:
    """A road user's class, box size (l, w, h) and its solids in the object frame."""

    object_type: str
    size_lwh: tuple[float, float, float]
    prims: Primitives


def sample_vehicle_type(rng: np.random.Generator) -> str:
    return str(rng.choice(VEHICLE_TYPES, p=_VEHICLE_MIX))


def sample_object(rng: np.random.Generator, object_type: str) -> ObjectModel:
    """One road user of ``object_type``: a size like KITTI's tracklets of that class and a look."""
    build = _BUILDERS[object_type]
    return build(rng)


def _pick(rng: np.random.Generator, palette: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    colour = palette[rng.choice(len(palette), p=p)]
    return np.clip(colour * rng.uniform(0.9, 1.1) + rng.normal(0, 0.015, 3), 0, 1)


def _box(x0, x1, y0, y1, z0, z1, material, colour) -> Primitives:
    centre = [(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2]
    return solid(Kind.BOX, centre, [(x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2], material, colour)


def _wheel(x: float, y: float, radius: float, width: float) -> Primitives:
    """A tyre: a cylinder whose axis is the object's y axis."""
    return solid(Kind.CYLINDER, [x, y, radius], [radius, radius, width / 2], Material.TYRE, _TYRE, rot_x(np.pi / 2))


def _wheels(l: float, w: float, radius: float, axles: list[float]) -> list[Primitives]:
    width = 0.22
    return [_wheel(x, side * (w / 2 - width / 2), radius, width) for x in axles for side in (-1, 1)]


def _car(rng: np.random.Generator) -> ObjectModel:
    l, w, h = rng.normal(4.15, 0.3), rng.normal(1.72, 0.07), rng.normal(1.50, 0.08)
    l, w, h = float(np.clip(l, 3.4, 5.0)), float(np.clip(w, 1.55, 1.95)), float(np.clip(h, 1.35, 1.75))
    paint = _pick(rng, _PAINT, _PAINT_P)
    radius = 0.31
    belt = 0.60 * h  # where the glasshouse starts
    cabin_l = rng.uniform(0.45, 0.55) * l
    cabin_x = -rng.uniform(0.0, 0.08) * l
    parts = [
        _box(-l / 2, l / 2, -w / 2, w / 2, 0.28, belt, Material.BODY, paint),
        _box(cabin_x - cabin_l / 2, cabin_x + cabin_l / 2, -0.44 * w, 0.44 * w, belt, h, Material.CABIN, paint),
        *_wheels(l, w, radius, [l / 2 - 0.8, -l / 2 + 0.75]),
    ]
    return ObjectModel("Car", (l, w, h), Primitives.concat(parts))


def _van(rng: np.random.Generator) -> ObjectModel:
    l, w, h = float(rng.uniform(4.6, 5.6)), float(rng.uniform(1.85, 2.05)), float(rng.uniform(1.9, 2.5))
    paint = _pick(rng, _PAINT, _PAINT_P)
    parts = [
        _box(-l / 2, l / 2, -w / 2, w / 2, 0.32, h, Material.CARGO, paint),
        *_wheels(l, w, 0.34, [l / 2 - 0.85, -l / 2 + 0.85]),
    ]
    return ObjectModel("Van", (l, w, h), Primitives.concat(parts))


def _truck(rng: np.random.Generator) -> ObjectModel:
    l, w, h = float(rng.uniform(6.5, 11.0)), float(rng.uniform(2.35, 2.55)), float(rng.uniform(2.9, 3.7))
    cab = _pick(rng, _PAINT, _PAINT_P)
    cargo = _pick(rng, _PAINT[:4])
    cab_l = 2.1
    parts = [
        _box(l / 2 - cab_l, l / 2, -w / 2, w / 2, 0.55, 0.82 * h, Material.CARGO, cab),
        _box(-l / 2, l / 2 - cab_l - 0.15, -w / 2, w / 2, 0.95, h, Material.BODY, cargo),
        _box(-l / 2 + 0.3, l / 2 - 0.2, -0.4 * w, 0.4 * w, 0.45, 0.95, Material.METAL, (0.12, 0.12, 0.12)),
        *_wheels(l, w, 0.5, [l / 2 - 1.2, -l / 2 + 2.2, -l / 2 + 1.0]),
    ]
    return ObjectModel("Truck", (l, w, h), Primitives.concat(parts))


def _person(rng: np.random.Generator, h: float, x: float, z0: float, legs: bool) -> list[Primitives]:
    """Torso, head and (standing) legs of a person whose head top is at ``h``."""
    top, skin, trousers = _pick(rng, _CLOTH), _pick(rng, _SKIN), _pick(rng, _TROUSERS)
    head_r = 0.115
    neck = h - 2 * head_r
    hip = z0 + 0.47 * (h - z0) if legs else z0
    parts = [
        solid(Kind.ELLIPSOID, [x, 0, h - head_r], [0.10, 0.09, head_r], Material.SKIN, skin),
        solid(Kind.CYLINDER, [x, 0, (hip + neck) / 2], [0.19, 0.19, (neck - hip) / 2], Material.CLOTH, top),
    ]
    if legs:
        for side in (-1, 1):
            leg = [x, side * 0.09, (z0 + hip) / 2]
            parts.append(solid(Kind.CYLINDER, leg, [0.075, 0.075, (hip - z0) / 2], Material.CLOTH, trousers))
    else:  # a rider's thighs, forward onto the saddle
        parts.append(_box(x - 0.05, x + 0.35, -0.16, 0.16, hip - 0.5, hip, Material.CLOTH, trousers))
    return parts


def _pedestrian(rng: np.random.Generator) -> ObjectModel:
    h = float(np.clip(rng.normal(1.74, 0.09), 1.45, 1.98))
    l, w = float(rng.uniform(0.55, 0.95)), float(rng.uniform(0.5, 0.75))
    return ObjectModel("Pedestrian", (l, w, h), Primitives.concat(_person(rng, h, 0.0, 0.0, legs=True)))


def _cyclist(rng: np.random.Generator) -> ObjectModel:
    l, w, h = float(rng.uniform(1.6, 1.9)), float(rng.uniform(0.5, 0.75)), float(rng.uniform(1.65, 1.9))
    frame = _pick(rng, _PAINT)
    radius = 0.34
    axle = l / 2 - radius - 0.02
    parts = [
        solid(Kind.CYLINDER, [axle, 0, radius], [radius, radius, 0.025], Material.TYRE, _TYRE, rot_x(np.pi / 2)),
        solid(Kind.CYLINDER, [-axle, 0, radius], [radius, radius, 0.025], Material.TYRE, _TYRE, rot_x(np.pi / 2)),
        _box(-axle, axle, -0.03, 0.03, 0.45, 0.75, Material.METAL, frame),
        *_person(rng, h, -0.15, 0.95, legs=False),
    ]
    return ObjectModel("Cyclist", (l, w, h), Primitives.concat(parts))


_BUILDERS = {"Car": _car, "Van": _van, "Truck": _truck, "Pedestrian": _pedestrian, "Cyclist": _cyclist}
