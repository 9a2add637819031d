"""Moving objects from a predicted BEV mask: what a planner consumes, and none of the paper's outputs give.

A detection is a connected region of moving cells (8-connected) with its
oriented extent in metres; the tracker links detections of successive frames
by nearest centre and gives each track a velocity over the ground. With the
camera's pose in a world frame the velocity is the object's own (ego motion
removed), expressed in the current camera frame; without poses it is relative
to the camera, and said so.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np

from bevmod_core.geometry import invert, transform_points
from bevmod_core.grid import BEVGrid


@dataclass(frozen=True)
class DetectedObject:
    x_m: float  # centre, camera-2 x (right)
    z_m: float  # centre, camera-2 z (forward)
    length_m: float  # the oriented rectangle's long side
    width_m: float
    heading_rad: float  # angle of the long side from the forward axis towards x, in [-pi/2, pi/2)
    area_m2: float
    score: float  # mean moving probability over the region
    track_id: int = -1
    velocity_mps: tuple[float, float] | None = None  # (vx, vz) in the current camera frame; None for a new track

    @property
    def distance_m(self) -> float:
        return float(np.hypot(self.x_m, self.z_m))

    def to_dict(self) -> dict[str, Any]:
        data = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        if self.velocity_mps is not None:
            data["velocity_mps"] = [round(v, 3) for v in self.velocity_mps]
            data["speed_mps"] = round(float(np.hypot(*self.velocity_mps)), 3)
        return data


def extract_objects(
    prob_moving: np.ndarray, grid: BEVGrid, threshold: float = 0.5, min_area_m2: float = 1.0
) -> list[DetectedObject]:
    """Connected regions of ``prob_moving >= threshold`` of at least ``min_area_m2``, nearest first."""
    mask = (prob_moving >= threshold).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    cell_area = grid.cell**2
    objects = []
    for region in range(1, count):
        cells = int(stats[region, cv2.CC_STAT_AREA])
        if cells * cell_area < min_area_m2:
            continue
        rows, cols = np.nonzero(labels == region)
        x, z = grid.to_metric(cols + 0.5, rows + 0.5)
        (cx, cz), (a, b), angle = cv2.minAreaRect(np.stack([x, z], axis=1).astype(np.float32))
        a, b = a + grid.cell, b + grid.cell  # the rectangle through cell centres, grown to the cells' edges
        # minAreaRect's angle turns its first side from the x axis; the long side's angle from z follows
        long_angle = np.deg2rad(angle) if a >= b else np.deg2rad(angle + 90.0)
        heading = (np.pi / 2 - long_angle + np.pi / 2) % np.pi - np.pi / 2
        objects.append(
            DetectedObject(
                x_m=float(cx),
                z_m=float(cz),
                length_m=float(max(a, b)),
                width_m=float(min(a, b)),
                heading_rad=float(heading),
                area_m2=cells * cell_area,
                score=float(prob_moving[rows, cols].mean()),
            )
        )
    return sorted(objects, key=lambda o: o.distance_m)


class ObjectTracker:
    """Greedy nearest-centre association between successive frames of one drive, and velocity by differences.

    ``gate_m`` bounds how far a centre may move between frames; a track not seen
    for ``max_missed`` frames ends. Velocities are smoothed exponentially
    (``smoothing`` is the weight of the newest difference).
    """

    def __init__(self, gate_m: float = 3.0, max_missed: int = 2, smoothing: float = 0.5):
        self.gate_m, self.max_missed, self.smoothing = gate_m, max_missed, smoothing
        self._tracks: dict[int, dict[str, Any]] = {}  # id -> world position, time, velocity, missed
        self._next_id = 0

    def update(
        self, objects: list[DetectedObject], timestamp_ns: int, T_world_camera: np.ndarray | None
    ) -> list[DetectedObject]:
        """Track ids and velocities for this frame's detections (camera frame if no pose is given)."""
        T = np.eye(4) if T_world_camera is None else T_world_camera
        # BEV centres lie on the camera's xz-plane; their height does not matter for motion over the ground
        world = transform_points(T, np.array([[o.x_m, 0.0, o.z_m] for o in objects]).reshape(-1, 3))
        pairs = sorted(
            (float(np.linalg.norm(world[i] - track["position"])), i, tid)
            for i in range(len(objects))
            for tid, track in self._tracks.items()
        )
        assigned: dict[int, int] = {}
        used: set[int] = set()
        for distance, i, tid in pairs:
            if distance <= self.gate_m and i not in assigned and tid not in used:
                assigned[i] = tid
                used.add(tid)
        R_camera_world = invert(T)[:3, :3]
        result = []
        for i, obj in enumerate(objects):
            if i in assigned:
                tid = assigned[i]
                track = self._tracks[tid]
                dt = (timestamp_ns - track["time"]) / 1e9
                step = (world[i] - track["position"]) / dt if dt > 0 else np.zeros(3)
                velocity = step if track["velocity"] is None else (
                    self.smoothing * step + (1 - self.smoothing) * track["velocity"])  # fmt: skip
            else:
                tid, velocity = self._next_id, None
                self._next_id += 1
            self._tracks[tid] = {"position": world[i], "time": timestamp_ns, "velocity": velocity, "missed": 0}
            v_cam = None if velocity is None else R_camera_world @ velocity
            result.append(
                replace(obj, track_id=tid, velocity_mps=None if v_cam is None else (float(v_cam[0]), float(v_cam[2])))
            )
        for tid in list(self._tracks):
            if tid not in assigned.values() and tid not in {r.track_id for r in result}:
                self._tracks[tid]["missed"] += 1
                if self._tracks[tid]["missed"] > self.max_missed:
                    del self._tracks[tid]
        return result
