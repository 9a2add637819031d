"""One tracklet in one frame, in rectified camera-2 coordinates, and the rule for which boxes are labelled.

Selection rule (README, "Which objects are labelled"): an object is drawn in the
masks when its class is one of ``LabelConfig.classes``, its BEV footprint
overlaps camera 2's horizontal field of view in front of the near plane
(``in_fov``), and its footprint overlaps the BEV grid (``in_range``). Occlusion
and truncation never remove an object; they are kept in the record.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from bevmod_core.geometry import box_corners, make_transform, rot_z, transform_points
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import Tracklet

# A half-plane a*x + b*z + c >= 0 of the camera-2 xz-plane.
HalfPlane = tuple[float, float, float]


@dataclass(frozen=True)
class ObjectBox:
    track_id: int
    object_type: str
    size_lwh: tuple[float, float, float]
    T_cam_box: np.ndarray  # box frame (x along length, y along width, z up, origin at the bottom centre) -> camera 2
    T_velo_box: np.ndarray  # the same box frame -> Velodyne

    @cached_property
    def corners_cam(self) -> np.ndarray:
        """(8, 3) corners; the first four are the bottom face, in polygon order."""
        return transform_points(self.T_cam_box, box_corners(np.array(self.size_lwh)))

    @cached_property
    def footprint_xz(self) -> np.ndarray:
        """(4, 2) bottom face in the camera-2 xz-plane (the BEV plane), in polygon order."""
        return self.corners_cam[:4][:, [0, 2]]

    @cached_property
    def center_cam(self) -> np.ndarray:
        return transform_points(self.T_cam_box, np.array([[0.0, 0.0, self.size_lwh[2] / 2]]))[0]

    @cached_property
    def yaw_cam(self) -> float:
        """KITTI's rotation_y: 0 when the box's length points along camera x, positive turning x towards -z."""
        heading = self.T_cam_box[:3, 0]
        return float(np.arctan2(-heading[2], heading[0]))

    @cached_property
    def distance_m(self) -> float:
        c = self.center_cam
        return float(np.hypot(c[0], c[2]))


def object_box(tracklet: Tracklet, index: int, T_cam2_velo: np.ndarray) -> ObjectBox:
    """The box of ``tracklet`` at its ``index``-th pose (KITTI boxes turn about the Velodyne z axis only)."""
    tx, ty, tz, _, _, rz = tracklet.poses[index]
    T_velo_box = make_transform(rot_z(rz), [tx, ty, tz])
    return ObjectBox(tracklet.track_id, tracklet.object_type, tracklet.size_lwh, T_cam2_velo @ T_velo_box, T_velo_box)


def fov_half_planes(P: np.ndarray, width: int, near_m: float) -> list[HalfPlane]:
    """Camera 2's horizontal field of view as half-planes of the xz-plane.

    A ground point (x, 0, z) projects inside columns [-0.5, width - 0.5] (pixel
    edges) iff ``h0 + 0.5 h2 >= 0`` and ``(width - 0.5) h2 - h0 >= 0`` with
    ``h = P [x, 0, z, 1]``, and lies in front when ``z >= near_m``.
    """
    r0, r2 = P[0], P[2]
    left = (r0[0] + 0.5 * r2[0], r0[2] + 0.5 * r2[2], r0[3] + 0.5 * r2[3])
    e = width - 0.5
    right = (e * r2[0] - r0[0], e * r2[2] - r0[2], e * r2[3] - r0[3])
    return [(0.0, 1.0, -near_m), left, right]


def grid_half_planes(grid: BEVGrid) -> list[HalfPlane]:
    return [(1.0, 0.0, -grid.x_min), (-1.0, 0.0, grid.x_max), (0.0, 1.0, -grid.z_min), (0.0, -1.0, grid.z_max)]


def clip_polygon(polygon: np.ndarray, half_planes: list[HalfPlane]) -> np.ndarray:
    """Sutherland–Hodgman: the part of a convex (k, 2) polygon inside every half-plane (maybe empty)."""
    points = [tuple(p) for p in np.asarray(polygon, dtype=np.float64)]
    for a, b, c in half_planes:
        kept: list[tuple[float, float]] = []
        for i, p in enumerate(points):
            q = points[(i + 1) % len(points)]
            fp, fq = a * p[0] + b * p[1] + c, a * q[0] + b * q[1] + c
            if fp >= 0:
                kept.append(p)
            if (fp >= 0) != (fq >= 0):
                s = fp / (fp - fq)
                kept.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
        points = kept
        if not points:
            break
    return np.array(points, dtype=np.float64).reshape(-1, 2)


def polygon_area(polygon: np.ndarray) -> float:
    if len(polygon) < 3:
        return 0.0
    x, z = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def overlaps(polygon: np.ndarray, half_planes: list[HalfPlane]) -> bool:
    """Whether a convex polygon has a part of positive area inside every half-plane."""
    return polygon_area(clip_polygon(polygon, half_planes)) > 1e-9
