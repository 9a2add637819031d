"""The ego vehicle's 6-DoF motion and the OXTS packets that record it.

Position and heading come from the ego's path on the road; the body pitches
when it brakes or accelerates and rolls in turns (about 0.2 degrees per m/s²),
with a little road roughness on top. Each OXTS packet is the devkit's inverse:
latitude and longitude by inverse Mercator with the scale of frame 0's
latitude, so that `bevmod_core.kitti.oxts.ego_poses` of the written packets
gives back exactly these poses. Velocities, accelerations and angular rates
are derivatives of the same motion, the latter two with an IMU's noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevmod_core.geometry import invert, make_transform, rot_x, rot_y, rot_z
from bevmod_core.kitti.oxts import EARTH_RADIUS_M, FIELD_INDEX, OXTS_FIELDS, latlon_from_mercator, mercator_scale
from bevmod_synth.calibration import IMU_HEIGHT_M
from bevmod_synth.road import Road
from bevmod_synth.traffic import EgoPath

GRAVITY = 9.81
PITCH_PER_ACCEL = 0.0035  # rad per m/s² of forward acceleration (the nose dips when braking)
ROLL_PER_ACCEL = 0.004  # rad per m/s² of leftward acceleration (the body leans out of the turn)
_H = 1e-3  # s, step of the central differences
_H_ACCEL = 0.01  # s, wider for accelerations: the speed profiles are piecewise linear on a 0.02 s grid


@dataclass(frozen=True)
class Geo:
    """Where frame 0 is on Earth."""

    lat: float
    lon: float
    alt: float


@dataclass(frozen=True)
class EgoMotion:
    path: EgoPath
    road: Road
    roughness: tuple[tuple[float, float, float], ...]  # (amplitude rad, wavelength m, phase) for pitch, then roll

    def planar(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.path.planar(self.road, t)

    def _velocity(self, t: np.ndarray) -> np.ndarray:
        x1, y1, _ = self.planar(t + _H)
        x0, y0, _ = self.planar(t - _H)
        return np.stack([x1 - x0, y1 - y0, np.zeros_like(x1)], axis=-1) / (2 * _H)

    def _specific_force_level(self, t: np.ndarray) -> np.ndarray:
        """Acceleration plus gravity's reaction, in the yaw-only (forward, left, up) frame."""
        a = (self._velocity(t + _H_ACCEL) - self._velocity(t - _H_ACCEL)) / (2 * _H_ACCEL)
        _, _, yaw = self.planar(t)
        c, s = np.cos(yaw), np.sin(yaw)
        return np.stack([c * a[:, 0] + s * a[:, 1], -s * a[:, 0] + c * a[:, 1], np.full(len(t), GRAVITY)], axis=-1)

    def attitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(roll, pitch, yaw) at ``t``."""
        t = np.asarray(t, dtype=np.float64)
        f = self._specific_force_level(t)
        distance = self.path.motion.u(t)
        bumps = [a * np.sin(2 * np.pi * distance / wl + ph) for a, wl, ph in self.roughness]
        pitch = -PITCH_PER_ACCEL * f[:, 0] + bumps[0]
        roll = ROLL_PER_ACCEL * f[:, 1] + bumps[1]
        _, _, yaw = self.planar(t)
        return roll, pitch, np.mod(yaw + np.pi, 2 * np.pi) - np.pi

    def T_map_imu(self, t: np.ndarray) -> np.ndarray:
        """(N, 4, 4) IMU poses in the map frame (x east, y north, z up, road at z = 0)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        x, y, _ = self.planar(t)
        roll, pitch, yaw = self.attitude(t)
        return np.stack(
            [
                make_transform(rot_z(c) @ rot_y(b) @ rot_x(a), [px, py, IMU_HEIGHT_M])
                for px, py, a, b, c in zip(x, y, roll, pitch, yaw, strict=True)
            ]
        )

    def oxts_packets(self, t: np.ndarray, geo: Geo, rng: np.random.Generator) -> np.ndarray:
        """(N, 30) packets, columns as `OXTS_FIELDS`."""
        t = np.asarray(t, dtype=np.float64)
        n = len(t)
        packets = np.zeros((n, len(OXTS_FIELDS)))
        col = FIELD_INDEX
        poses = self.T_map_imu(t)
        scale = mercator_scale(geo.lat)
        tx0 = scale * EARTH_RADIUS_M * np.deg2rad(geo.lon)
        ty0 = scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + geo.lat) / 2.0))
        lat, lon = latlon_from_mercator(
            tx0 + poses[:, 0, 3] - poses[0, 0, 3], ty0 + poses[:, 1, 3] - poses[0, 1, 3], scale
        )
        roll, pitch, yaw = self.attitude(t)
        packets[:, col["lat"]], packets[:, col["lon"]] = lat, lon
        packets[:, col["alt"]] = geo.alt + poses[:, 2, 3] - IMU_HEIGHT_M
        packets[:, col["roll"]], packets[:, col["pitch"]], packets[:, col["yaw"]] = roll, pitch, yaw
        v = self._velocity(t)
        c, s = np.cos(yaw), np.sin(yaw)
        packets[:, col["vn"]], packets[:, col["ve"]] = v[:, 1], v[:, 0]
        packets[:, col["vf"]], packets[:, col["vl"]] = c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]
        packets[:, col["vu"]] = 0.0
        f_level = self._specific_force_level(t)
        R_level_body = np.stack([rot_y(b) @ rot_x(a) for a, b in zip(roll, pitch, strict=True)])
        f_body = np.einsum("nji,nj->ni", R_level_body, f_level)
        w_body = self._body_rates(t)
        w_level = np.einsum("nij,nj->ni", R_level_body, w_body)
        accel_noise = rng.normal(0, 0.03, (n, 6)) + rng.normal(0, 0.05, 6)  # white noise plus a bias
        gyro_noise = rng.normal(0, 0.0008, (n, 6)) + rng.normal(0, 0.0005, 6)
        packets[:, [col[k] for k in ("ax", "ay", "az", "af", "al", "au")]] = np.c_[f_body, f_level] + accel_noise
        packets[:, [col[k] for k in ("wx", "wy", "wz", "wf", "wl", "wu")]] = np.c_[w_body, w_level] + gyro_noise
        packets[:, col["pos_accuracy"]] = 0.3 + 0.2 * np.sin(t / 7.0 + rng.uniform(0, 6)) ** 2
        packets[:, col["vel_accuracy"]] = 0.02 + 0.01 * np.sin(t / 5.0 + rng.uniform(0, 6)) ** 2
        packets[:, col["navstat"]] = 4
        packets[:, col["numsats"]] = int(rng.integers(7, 12))
        packets[:, [col["posmode"], col["velmode"], col["orimode"]]] = 6
        return packets

    def _body_rates(self, t: np.ndarray) -> np.ndarray:
        """Angular velocity in the body frame: the skew part of R(t)ᵀ Ṙ(t)."""
        R = self.T_map_imu(t)[:, :3, :3]
        dR = (self.T_map_imu(t + _H)[:, :3, :3] - self.T_map_imu(t - _H)[:, :3, :3]) / (2 * _H)
        W = np.einsum("nji,njk->nik", R, dR)
        return np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=-1) / 2


def T_world_imu(poses_map: np.ndarray) -> np.ndarray:
    """Poses relative to frame 0, the devkit's world frame."""
    return np.einsum("ij,njk->nik", invert(poses_map[0]), poses_map)


def format_packet(packet: np.ndarray) -> str:
    """One line as KITTI writes it: floats at full precision, the five status fields as integers."""
    floats = " ".join(repr(float(v)) for v in packet[: FIELD_INDEX["navstat"]])
    ints = " ".join(str(int(v)) for v in packet[FIELD_INDEX["navstat"] :])
    return f"{floats} {ints}\n"
