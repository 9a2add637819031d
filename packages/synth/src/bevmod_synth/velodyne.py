"""An HDL-64E-like Velodyne: 64 beams from +2 to -24.8 degrees, one full turn per scan, ray-cast.

The beams follow the sensor's two blocks (32 upper lasers about 1/3 degree
apart down to -8.33 degrees, 32 lower ones about 1/2 degree apart); the
azimuth step is 0.18 degrees. Returns beyond 120 m are dropped, as are about
2 % at random; ranges get 2 cm of noise. ``fov_deg`` below 360 records only
that much of the turn, centred ahead (on the Velodyne's x axis, where camera 2
looks): the rest of the turn is never ray-cast. Reflectance comes from the surface
material and the angle of incidence. The sweep is taken as instantaneous at
the frame time (KITTI's scans are motion-distorted over their 0.1 s turn).
"""

from __future__ import annotations

import numpy as np

from bevmod_synth.objects import REFLECTANCE, Material
from bevmod_synth.raycast import GROUND, NO_HIT, Primitives, cast, local_normals, rotate
from bevmod_synth.textures import Ground

ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.8, 32)])
AZIMUTH_STEP_DEG = 0.18
MAX_RANGE_M = 120.0
RANGE_NOISE_M = 0.02
DROPOUT = 0.02
_REFLECTANCE = np.array([REFLECTANCE.get(Material(m), np.nan) for m in range(max(Material) + 1)])  # by material value


class Velodyne:
    """The scanner mounted at ``T_imu_velo`` on the ego."""

    def __init__(self, T_imu_velo: np.ndarray, azimuth_step_deg: float = AZIMUTH_STEP_DEG, fov_deg: float = 360.0):
        self.T_imu_velo = T_imu_velo
        self.elevation = np.deg2rad(ELEVATIONS_DEG)
        self.turn_columns = round(360.0 / azimuth_step_deg)
        # column 0 looks backwards and the turn goes counter-clockwise, so the seam is behind the car
        turn = -np.pi + (np.arange(self.turn_columns) + 0.5) * (2 * np.pi / self.turn_columns)
        recorded = np.flatnonzero(np.abs(turn) <= np.deg2rad(fov_deg) / 2 + 1e-9)  # one run of columns around 0
        self.first_column = int(recorded[0])
        self.azimuth = turn[recorded]
        el, az = np.meshgrid(self.elevation, self.azimuth, indexing="ij")
        self.dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)

    def scan(
        self, T_map_imu: np.ndarray, prims: Primitives, ground: Ground, texture_seed: int, seed: tuple
    ) -> np.ndarray:
        """(N, 4) float32 x, y, z, reflectance in the Velodyne frame."""
        T_map_velo = T_map_imu @ self.T_imu_velo
        R, origin = T_map_velo[:3, :3], T_map_velo[:3, 3]
        dirs = rotate(self.dirs, R)
        T_velo_map = np.linalg.inv(T_map_velo)
        rects = self._windows(prims.corners() @ T_velo_map[:3, :3].T + T_velo_map[:3, 3])
        hits = cast(origin, dirs, prims, rects, np.full(dirs.shape[:2], MAX_RANGE_M))
        keep = (hits.prim != NO_HIT) & (hits.t < MAX_RANGE_M)
        rng = np.random.default_rng(np.random.SeedSequence(list(seed)))
        keep &= rng.random(keep.shape) >= DROPOUT
        rays = np.flatnonzero(keep)  # the returns, as flat ray indices: take() is several times faster than a mask
        t_true = hits.t.reshape(-1)[rays]
        prim = hits.prim.reshape(-1)[rays]
        map_dirs = np.take(dirs.reshape(-1, 3), rays, axis=0)
        points_map = origin + t_true[:, None] * map_dirs
        reflect = np.empty(len(t_true))
        on_ground = np.flatnonzero(prim == GROUND)
        r = ground.reflectance(points_map[on_ground, 0], points_map[on_ground, 1], texture_seed)  # not its colour
        reflect[on_ground] = r * (0.4 + 0.6 * np.abs(map_dirs[on_ground, 2]))
        # solids a kind at a time, each point with its own solid's pose and size
        on_solid = np.flatnonzero(prim >= 0)
        for kind in np.unique(prims.kind[prim[on_solid]]):
            idx = on_solid[prims.kind[prim[on_solid]] == kind]
            p = prim[idx]
            Rp = prims.rotation[p]
            local = np.einsum("nj,nji->ni", points_map[idx] - prims.centre[p], Rp)
            n = np.einsum("nj,nij->ni", local_normals(int(kind), local, prims.half[p]), Rp)
            incidence = np.abs(np.einsum("ij,ij->i", n, map_dirs[idx]))
            reflect[idx] = _REFLECTANCE[prims.material[p]] * (0.5 + 0.5 * incidence)
        reflect = np.clip(reflect + rng.normal(0, 0.02, len(reflect)), 0.0, 0.99)
        scan = np.empty((len(rays), 4), dtype=np.float32)
        scan[:, :3] = (
            np.take(self.dirs.reshape(-1, 3), rays, axis=0)
            * (t_true + rng.normal(0, RANGE_NOISE_M, len(t_true)))[:, None]
        )
        scan[:, 3] = reflect
        return scan

    def _windows(self, corners_velo: np.ndarray) -> list[list[tuple[int, int, int, int]]]:
        """Per solid, the (beam, column) windows its bounding box can cover among the recorded columns."""
        first, recorded = self.first_column, len(self.azimuth)
        return [
            [(a, b, max(lo, first) - first, min(hi, first + recorded) - first) for a, b, lo, hi in windows
             if min(hi, first + recorded) > max(lo, first)]
            for windows in self._turn_windows(corners_velo)
        ]  # fmt: skip

    def _turn_windows(self, corners_velo: np.ndarray) -> list[list[tuple[int, int, int, int]]]:
        """Per solid, the (beam, column) windows of the full turn its bounding box can cover, split at the seam."""
        cols = self.turn_columns
        step = 2 * np.pi / cols
        centre = corners_velo.mean(axis=1)
        radius = np.linalg.norm(corners_velo[:, :, :2] - centre[:, None, :2], axis=2).max(axis=1)
        rho = np.hypot(centre[:, 0], centre[:, 1])
        z0, z1 = corners_velo[:, :, 2].min(axis=1), corners_velo[:, :, 2].max(axis=1)
        near, far = np.maximum(rho - radius, 0.05), rho + radius
        # elevation bounds that hold for any point of the box: highest seen from nearest, lowest likewise
        top = np.arctan2(z1, np.where(z1 > 0, near, far)) + 1e-3
        bottom = np.arctan2(z0, np.where(z0 < 0, near, far)) - 1e-3
        descending = self.elevation[::-1]
        r0 = len(descending) - np.searchsorted(descending, top, side="right")
        r1 = len(descending) - np.searchsorted(descending, bottom, side="left")
        mid = np.arctan2(centre[:, 1], centre[:, 0])
        rel = np.mod(np.arctan2(corners_velo[:, :, 1], corners_velo[:, :, 0]) - mid[:, None] + np.pi, 2 * np.pi) - np.pi
        c0 = np.floor((mid + rel.min(axis=1) + np.pi) / step).astype(int) - 1
        c1 = np.ceil((mid + rel.max(axis=1) + np.pi) / step).astype(int) + 1
        around = rho <= radius  # the sensor is inside the box's footprint circle: all around
        far_away = rho - radius > MAX_RANGE_M
        windows: list[list[tuple[int, int, int, int]]] = []
        for p in range(len(corners_velo)):
            a, b, lo, hi = int(r0[p]), int(r1[p]), int(c0[p]), int(c1[p])
            if far_away[p] or a >= b:
                windows.append([])
            elif around[p] or hi - lo >= cols:
                windows.append([(a, b, 0, cols)])
            elif lo < 0:
                windows.append([(a, b, 0, hi), (a, b, cols + lo, cols)])
            elif hi > cols:
                windows.append([(a, b, lo, cols), (a, b, 0, hi - cols)])
            else:
                windows.append([(a, b, lo, hi)])
        return windows
