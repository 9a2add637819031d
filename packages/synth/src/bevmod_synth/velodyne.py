"""An HDL-64E-like Velodyne: 64 beams from +2 to -24.8 degrees, one full turn per scan, ray-cast.

The beams follow the sensor's two blocks (32 upper lasers about 1/3 degree
apart down to -8.33 degrees, 32 lower ones about 1/2 degree apart); the
azimuth step is 0.18 degrees. Returns beyond 120 m are dropped, as are about
2 % at random; ranges get 2 cm of noise. Reflectance comes from the surface
material and the angle of incidence. The sweep is taken as instantaneous at
the frame time (KITTI's scans are motion-distorted over their 0.1 s turn).
"""

from __future__ import annotations

import numpy as np

from bevmod_synth.objects import REFLECTANCE
from bevmod_synth.raycast import GROUND, NO_HIT, Primitives, cast, local_normals
from bevmod_synth.textures import ground_albedo

ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.8, 32)])
AZIMUTH_STEP_DEG = 0.18
MAX_RANGE_M = 120.0
RANGE_NOISE_M = 0.02
DROPOUT = 0.02


class Velodyne:
    """The scanner mounted at ``T_imu_velo`` on the ego."""

    def __init__(self, T_imu_velo: np.ndarray, azimuth_step_deg: float = AZIMUTH_STEP_DEG):
        self.T_imu_velo = T_imu_velo
        self.elevation = np.deg2rad(ELEVATIONS_DEG)
        cols = round(360.0 / azimuth_step_deg)
        # column 0 looks backwards and the turn goes counter-clockwise, so the seam is behind the car
        self.azimuth = -np.pi + (np.arange(cols) + 0.5) * (2 * np.pi / cols)
        el, az = np.meshgrid(self.elevation, self.azimuth, indexing="ij")
        self.dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)

    def scan(
        self, T_map_imu: np.ndarray, prims: Primitives, ground: tuple, texture_seed: int, seed: tuple
    ) -> np.ndarray:
        """(N, 4) float32 x, y, z, reflectance in the Velodyne frame."""
        road, crossing_s = ground
        T_map_velo = T_map_imu @ self.T_imu_velo
        R, origin = T_map_velo[:3, :3], T_map_velo[:3, 3]
        dirs = self.dirs @ R.T
        T_velo_map = np.linalg.inv(T_map_velo)
        rects = self._windows(prims.corners() @ T_velo_map[:3, :3].T + T_velo_map[:3, 3])
        hits = cast(origin, dirs, prims, rects, MAX_RANGE_M)
        keep = (hits.prim != NO_HIT) & (hits.t < MAX_RANGE_M)
        rng = np.random.default_rng(np.random.SeedSequence(list(seed)))
        keep &= rng.random(keep.shape) >= DROPOUT
        t = hits.t[keep] + rng.normal(0, RANGE_NOISE_M, int(keep.sum()))
        prim = hits.prim[keep]
        local_dirs = self.dirs[keep]
        reflect = np.empty(len(t))
        points_map = origin + hits.t[keep][:, None] * dirs[keep]
        on_ground = prim == GROUND
        if on_ground.any():
            s, d = road.to_road(points_map[on_ground, 0], points_map[on_ground, 1])
            _, r = ground_albedo(s, d, road.section, crossing_s, texture_seed)
            reflect[on_ground] = r * (0.4 + 0.6 * np.abs(dirs[keep][on_ground, 2]))
        for p in np.unique(prim[~on_ground]):
            m = prim == p
            Rp, cp = prims.rotation[p], prims.centre[p]
            local = (points_map[m] - cp) @ Rp
            n = local_normals(int(prims.kind[p]), local, prims.half[p]) @ Rp.T
            incidence = np.abs(np.einsum("ij,ij->i", n, dirs[keep][m]))
            reflect[m] = REFLECTANCE[int(prims.material[p])] * (0.5 + 0.5 * incidence)
        reflect = np.clip(reflect + rng.normal(0, 0.02, len(reflect)), 0.0, 0.99)
        xyz = local_dirs * t[:, None]
        return np.c_[xyz, reflect].astype(np.float32)

    def _windows(self, corners_velo: np.ndarray) -> list[list[tuple[int, int, int, int]]]:
        """Per solid, the (beam, column) windows its bounding box can cover, split at the seam behind."""
        cols = len(self.azimuth)
        step = 2 * np.pi / cols
        windows: list[list[tuple[int, int, int, int]]] = []
        for box in corners_velo:
            centre = box.mean(axis=0)
            radius = np.max(np.linalg.norm(box[:, :2] - centre[:2], axis=1))
            rho = np.hypot(*centre[:2])
            if rho - radius > MAX_RANGE_M:
                windows.append([])
                continue
            z0, z1 = box[:, 2].min(), box[:, 2].max()
            near, far = max(rho - radius, 0.05), rho + radius
            top = np.arctan2(z1, near if z1 > 0 else far)
            bottom = np.arctan2(z0, near if z0 < 0 else far)
            rows = np.flatnonzero((self.elevation <= top + 1e-3) & (self.elevation >= bottom - 1e-3))
            if not len(rows):
                windows.append([])
                continue
            r0, r1 = int(rows[0]), int(rows[-1]) + 1
            if rho <= radius:  # the sensor is inside the box's footprint circle: all around
                windows.append([(r0, r1, 0, cols)])
                continue
            mid = np.arctan2(centre[1], centre[0])
            rel = np.mod(np.arctan2(box[:, 1], box[:, 0]) - mid + np.pi, 2 * np.pi) - np.pi
            lo, hi = mid + rel.min(), mid + rel.max()
            c0 = int(np.floor((lo + np.pi) / step)) - 1
            c1 = int(np.ceil((hi + np.pi) / step)) + 1
            if c0 < 0:
                windows.append([(r0, r1, 0, c1), (r0, r1, cols + c0, cols)])
            elif c1 > cols:
                windows.append([(r0, r1, c0, cols), (r0, r1, 0, c1 - cols)])
            else:
                windows.append([(r0, r1, c0, c1)])
        return windows
