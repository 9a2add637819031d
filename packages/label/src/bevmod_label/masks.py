"""The masks of one frame: BEV footprints on the grid, and camera 2's front-view label map.

Both paint the labelled objects far to near, so a nearer object wins where two
overlap (in the image that is occlusion; in BEV it only decides the class id).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from bevmod_core.grid import BEVGrid
from bevmod_core.labels import FRONT_VIEW_MOVING, FRONT_VIEW_STATIC, class_layer_value
from bevmod_label.boxes import ObjectBox

_SUBPIXEL_BITS = 4  # cv2 polygon vertices in 1/16 pixel


def footprint_cells(footprint_xz: np.ndarray, center_xz: np.ndarray, grid: BEVGrid) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the cells whose centre lies inside the footprint, plus the cell holding the object's centre.

    The centre cell makes every object inside the grid mark at least one cell,
    however small it is against the cell size.
    """
    col, row = grid.to_pixel(footprint_xz[:, 0], footprint_xz[:, 1])
    c0, c1 = max(int(np.floor(col.min())), 0), min(int(np.ceil(col.max())), grid.cols)
    r0, r1 = max(int(np.floor(row.min())), 0), min(int(np.ceil(row.max())), grid.rows)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    pc, pr = cc.ravel() + 0.5, rr.ravel() + 0.5
    inside = np.ones(pc.shape, dtype=bool)
    poly = np.stack([col, row], axis=1)
    orientation = np.sign(_cross(poly[1] - poly[0], poly[2] - poly[1]))
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        inside &= orientation * ((b[0] - a[0]) * (pr - a[1]) - (b[1] - a[1]) * (pc - a[0])) >= 0
    rows, cols = rr.ravel()[inside], cc.ravel()[inside]
    if grid.contains(center_xz[0], center_xz[1]):
        ccol, crow = grid.to_pixel(center_xz[0], center_xz[1])
        rows = np.append(rows, int(crow))
        cols = np.append(cols, int(ccol))
    return rows, cols


def bev_layers(boxes: Sequence[ObjectBox], moving: Sequence[bool], grid: BEVGrid) -> dict[str, np.ndarray]:
    """uint8 layers ``moving``, ``static`` (0/1) and ``class_id`` (0 none, else `class_layer_value` of the class)."""
    layers = {name: np.zeros(grid.shape, dtype=np.uint8) for name in ("moving", "static", "class_id")}
    for i in _far_to_near(boxes):
        box = boxes[i]
        rows, cols = footprint_cells(box.footprint_xz, box.center_cam[[0, 2]], grid)
        layers["moving" if moving[i] else "static"][rows, cols] = 1
        layers["class_id"][rows, cols] = class_layer_value(box.object_type)
    return layers


def front_view_map(
    boxes: Sequence[ObjectBox], moving: Sequence[bool], P: np.ndarray, size: tuple[int, int], near_m: float
) -> np.ndarray:
    """uint8 (height, width): 0 background, 1 moving, 2 static; each box's projected hull, nearer on top."""
    width, height = size
    label = np.zeros((height, width), dtype=np.uint8)
    scale = 1 << _SUBPIXEL_BITS
    for i in _far_to_near(boxes):
        points = clip_box_to_near_plane(boxes[i].corners_cam, near_m)
        if len(points) < 3:
            continue
        h = points @ P[:, :3].T + P[:, 3]
        uv = h[:, :2] / h[:, 2:3]
        hull = cv2.convexHull(np.round(uv * scale).astype(np.int32))
        value = FRONT_VIEW_MOVING if moving[i] else FRONT_VIEW_STATIC
        cv2.fillConvexPoly(label, hull, value, lineType=cv2.LINE_8, shift=_SUBPIXEL_BITS)
    return label


_BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def clip_box_to_near_plane(corners: np.ndarray, near_m: float) -> np.ndarray:
    """The vertices of a box's part in front of ``z = near_m``: corners in front plus edge crossings."""
    z = corners[:, 2]
    points = [corners[z >= near_m]]
    for a, b in _BOX_EDGES:
        if (z[a] >= near_m) != (z[b] >= near_m):
            s = (near_m - z[a]) / (z[b] - z[a])
            points.append((corners[a] + s * (corners[b] - corners[a]))[None])
    return np.concatenate(points)


def _far_to_near(boxes: Sequence[ObjectBox]) -> list[int]:
    return sorted(range(len(boxes)), key=lambda i: -boxes[i].distance_m)


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])
