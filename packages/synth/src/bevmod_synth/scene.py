"""One drive's world, decided by (seed, drive number): road, traffic, scenery, light, ego motion, times."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np

from bevmod_core.geometry import rot_z
from bevmod_synth.camera import Lighting
from bevmod_synth.ego import EgoMotion, Geo
from bevmod_synth.motion import Track
from bevmod_synth.raycast import Primitives
from bevmod_synth.road import Road, sample_road
from bevmod_synth.scenery import sample_scenery
from bevmod_synth.textures import Ground
from bevmod_synth.traffic import EGO_START_S, Traffic, sample_traffic

FRAME_PERIOD_S = 0.1  # OXTS and the sensors synchronised to it run at 10 Hz
_DAY_START = dt.datetime(2011, 9, 26, 12, 0, tzinfo=dt.timezone.utc)
_NEAR_M = 170.0  # agents farther than this from the ego are not drawn


@dataclass(frozen=True)
class DriveScene:
    number: int
    road: Road
    traffic: Traffic
    ego: EgoMotion
    scenery: Primitives
    lighting: Lighting
    geo: Geo
    times: np.ndarray  # (F,) s since frame 0
    timestamps_ns: np.ndarray  # (F,) int64 UTC
    T_map_imu: np.ndarray  # (F, 4, 4)
    tracks: list[Track]  # per agent, at the frame times
    texture_seed: int

    @property
    def num_frames(self) -> int:
        return len(self.times)

    def prims_at(self, frame: int) -> Primitives:
        """Every solid at ``frame``: the scenery, and each nearby agent placed at its pose (owner = agent index)."""
        ego_xy = self.T_map_imu[frame, :2, 3]
        parts = [self.scenery]
        for i, (agent, track) in enumerate(zip(self.traffic.agents, self.tracks, strict=True)):
            x, y, yaw = track.x[frame], track.y[frame], track.yaw[frame]
            if np.hypot(x - ego_xy[0], y - ego_xy[1]) < _NEAR_M:
                parts.append(agent.model.prims.placed(rot_z(yaw), np.array([x, y, 0.0]), owner=i))
        return Primitives.concat(parts)

    @property
    def ground(self) -> Ground:
        junction = self.traffic.junction
        return Ground(self.road, None if junction is None else junction.s)

    def T_map_object(self, agent: int, frame: int) -> np.ndarray:
        track = self.tracks[agent]
        T = np.eye(4)
        T[:3, :3] = rot_z(track.yaw[frame])
        T[:2, 3] = track.x[frame], track.y[frame]
        return T


def build_scene(seed: int, number: int, frames: int) -> DriveScene:
    """The drive numbered ``number`` of the run with ``seed``: the same whatever else the run holds."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, number]))
    start_ns = int((_DAY_START.timestamp() + 300 * number + rng.uniform(0, 240)) * 1e9)
    jitter = np.round(rng.uniform(-8e5, 8e5, frames)).astype(np.int64)  # ±0.8 ms, as the logger's
    jitter[0] = 0
    offsets = np.arange(frames, dtype=np.int64) * int(FRAME_PERIOD_S * 1e9) + jitter
    times = offsets / 1e9
    duration = float(times[-1])
    road = sample_road(rng, EGO_START_S + 14.0 * duration + 250.0, float(rng.uniform(-np.pi, np.pi)))
    traffic = sample_traffic(rng, road, duration)
    scenery = sample_scenery(rng, road, traffic.junction, traffic.span)
    roughness = tuple(
        (float(rng.uniform(0.0005, 0.002)), float(rng.uniform(4.0, 25.0)), float(rng.uniform(0, 6.3))) for _ in range(2)
    )
    ego = EgoMotion(traffic.ego, road, roughness)
    elevation, azimuth = np.deg2rad(rng.uniform(25, 60)), rng.uniform(-np.pi, np.pi)
    sun = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    geo = Geo(
        lat=float(rng.uniform(48.99, 49.03)), lon=float(rng.uniform(8.37, 8.47)), alt=float(rng.uniform(110, 125))
    )
    return DriveScene(
        number=number,
        road=road,
        traffic=traffic,
        ego=ego,
        scenery=scenery,
        lighting=Lighting(sun),
        geo=geo,
        times=times,
        timestamps_ns=start_ns + offsets,
        T_map_imu=ego.T_map_imu(times),
        tracks=[a.placement.at(road, times) for a in traffic.agents],
        texture_seed=int(rng.integers(1 << 30)),
    )
