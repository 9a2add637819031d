"""Motion along a path: a speed profile over time, and its placement on the road.

A `Profile` integrates a speed that ramps towards targets at given rates on a
fine time grid, so standing still is exactly zero speed and zero displacement.
A `Motion` shifts a profile in time and distance; that is how a queue of
vehicles is made (Newell's car-following model: each vehicle repeats its
leader's trajectory ``tau`` seconds later and ``delta`` metres behind).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevmod_synth.road import Road

PROFILE_DT = 0.02  # s


@dataclass(frozen=True)
class Profile:
    """Distance and speed over time on a grid from ``t0`` with step ``dt``; constant speed beyond its ends."""

    t0: float
    dt: float
    speed_grid: np.ndarray
    distance_grid: np.ndarray

    @classmethod
    def drive(
        cls, v_start: float, events: list[tuple[float, float, float]], t0: float, t1: float, dt: float = PROFILE_DT
    ) -> Profile:
        """Start at ``v_start``; from each event's time on, ramp towards its target speed at its rate (m/s²).

        Reaching the target exactly (not overshooting), so a stop is exactly zero speed.
        """
        n = int(np.ceil((t1 - t0) / dt)) + 1
        t = t0 + dt * np.arange(n)
        v = np.empty(n)
        # piece by piece between event times: a ramp from the speed at the piece's start towards its target
        events = sorted(events)
        before = [e for e in events if e[0] <= t0]
        first = (t0, *before[-1][1:]) if before else (t0, v_start, 1.0)
        pieces = [first] + [e for e in events if e[0] > t0]
        v_at = v_start
        for k, (start, target, rate) in enumerate(pieces):
            end = pieces[k + 1][0] if k + 1 < len(pieces) else np.inf
            piece = (t >= start) & (t < end)
            gap, sign = abs(target - v_at), np.sign(target - v_at)
            v[piece] = v_at + sign * np.minimum(rate * (t[piece] - start), gap)
            v_at = v_at + sign * min(rate * (end - start), gap)
        distance = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
        return cls(t0, dt, v, distance)

    @classmethod
    def constant(cls, v: float, t0: float, t1: float) -> Profile:
        return cls.drive(v, [], t0, t1)

    @property
    def times(self) -> np.ndarray:
        return self.t0 + self.dt * np.arange(len(self.speed_grid))

    def distance(self, t: np.ndarray | float) -> np.ndarray:
        """The integral of the piecewise-linear speed: smooth, so its derivatives are the speed and acceleration."""
        t = np.asarray(t, dtype=np.float64)
        i = np.clip(np.floor((t - self.t0) / self.dt).astype(np.int64), 0, len(self.speed_grid) - 2)
        tau = np.clip(t - (self.t0 + i * self.dt), 0.0, self.dt)
        v0, v1 = self.speed_grid[i], self.speed_grid[i + 1]
        d = self.distance_grid[i] + v0 * tau + 0.5 * (v1 - v0) / self.dt * tau * tau
        t_end = self.times[-1]
        d = np.where(t < self.t0, (t - self.t0) * self.speed_grid[0], d)
        return np.where(t > t_end, self.distance_grid[-1] + (t - t_end) * self.speed_grid[-1], d)

    def speed(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        return np.interp(t, self.times, self.speed_grid)

    def time_at(self, distance: float) -> float:
        """First time the distance reaches ``distance`` (extrapolated at the end speeds)."""
        grid = self.distance_grid
        if distance <= grid[0]:
            return float(self.t0 + (distance - grid[0]) / max(self.speed_grid[0], 1e-9))
        if distance >= grid[-1]:
            return float(self.times[-1] + (distance - grid[-1]) / max(self.speed_grid[-1], 1e-9))
        i = int(np.searchsorted(grid, distance, side="left"))
        step = grid[i] - grid[i - 1]
        return float(self.times[i - 1] + self.dt * (distance - grid[i - 1]) / step)


@dataclass(frozen=True)
class Motion:
    """Path coordinate ``u(t) = offset + profile.distance(t - delay)``."""

    profile: Profile
    delay: float = 0.0
    offset: float = 0.0

    def u(self, t: np.ndarray | float) -> np.ndarray:
        return self.offset + self.profile.distance(np.asarray(t) - self.delay)

    def speed(self, t: np.ndarray | float) -> np.ndarray:
        return self.profile.speed(np.asarray(t) - self.delay)

    def follower(self, tau: float, delta: float) -> Motion:
        """Newell's follower: this motion ``tau`` s later and ``delta`` m behind."""
        return Motion(self.profile, self.delay + tau, self.offset - delta)


@dataclass(frozen=True)
class Track:
    """An object's planar pose over time in the map frame (x, y on the road surface, yaw about z)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray

    def __len__(self) -> int:
        return len(self.x)


def along_road(road: Road, motion: Motion, direction: int, d: float, times: np.ndarray) -> Track:
    """Following the road at offset ``d``; ``direction`` +1 towards increasing s, -1 against it.

    The motion's distance is along the object's own parallel to the centreline (see `Road.lane_u`).
    """
    s = road.lane_s(direction * motion.u(times), d)
    x, y, heading = road.place(s, np.full_like(s, d))
    yaw = heading if direction > 0 else heading + np.pi
    return Track(x, y, _wrap(yaw), motion.speed(times))


def across_road(road: Road, s: float, motion: Motion, direction: int, d_start: float, times: np.ndarray) -> Track:
    """Crossing the road at ``s`` from offset ``d_start``, ``direction`` +1 to the left, -1 to the right."""
    d = d_start + direction * motion.u(times)
    x, y, heading = road.place(np.full_like(d, s), d)
    return Track(x, y, _wrap(heading + direction * np.pi / 2), motion.speed(times))


def standing(x: float, y: float, yaw: float, count: int) -> Track:
    return Track(np.full(count, x), np.full(count, y), np.full(count, _wrap(yaw)), np.zeros(count))


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return np.mod(np.asarray(a) + np.pi, 2 * np.pi) - np.pi
