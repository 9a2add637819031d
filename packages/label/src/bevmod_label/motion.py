"""Moving or static: a decision per object and frame from the object's world-frame trajectory.

Pure functions of (times, positions) so they can be tested without a drive.
The rules, in the order they apply (README, "Moving or static"):

1. A track of one frame carries no motion evidence: static (``single_frame``).
2. A track shorter than the window is decided as a whole: moving iff it covers
   ``short_track_displacement_m`` at more than ``moving_speed_mps`` (``short_track``).
3. A track whose smoothed path fits in ``static_track_extent_m`` is static
   throughout, however much its boxes jitter frame to frame (``static_track``).
4. Otherwise each frame gets a windowed speed: the distance between the median
   position of the half-window before it and of the half-window after it,
   over the time between their median times. Medians ignore a few glitched
   boxes; for constant acceleration the estimate is the speed at the frame.
   Hysteresis as in Canny's edge linking: a run of frames faster than
   ``static_speed_mps`` is moving if it is faster than ``moving_speed_mps``
   somewhere; static gaps shorter than ``min_static_gap_s`` between moving
   runs are filled (``window``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevmod_core.kitti import Tracklet
from bevmod_label.config import LabelConfig


@dataclass(frozen=True)
class MotionDecision:
    moving: np.ndarray  # bool (n,)
    speed_mps: np.ndarray  # float (n,), the windowed ground speed
    decided_by: str  # the rule that decided the track (see the module docstring)


def world_positions(tracklet: Tracklet, T_world_imu: np.ndarray, T_imu_velo: np.ndarray) -> np.ndarray:
    """(n, 3) world positions of the box's bottom-face centre: ``T_world_imu(t) · T_imu_velo · p_velo(t)``."""
    T_world_velo = T_world_imu[tracklet.frames] @ T_imu_velo
    p_velo = tracklet.poses[:, :3]
    return np.einsum("nij,nj->ni", T_world_velo[:, :3, :3], p_velo) + T_world_velo[:, :3, 3]


def windowed_speed(times_s: np.ndarray, xy: np.ndarray, window_s: float) -> np.ndarray:
    """Per frame: |median xy after - median xy before| / (median time after - median time before).

    The halves are the frames within ``window_s / 2`` before and after the frame
    (both include it); at a track's ends they shrink to what the track has.
    """
    n = len(times_s)
    half = window_s / 2
    first = np.searchsorted(times_s, times_s - half - 1e-9, side="left")
    last = np.searchsorted(times_s, times_s + half + 1e-9, side="right")
    speed = np.zeros(n)
    for i in range(n):
        before, after = slice(first[i], i + 1), slice(i, last[i])
        dt = np.median(times_s[after]) - np.median(times_s[before])
        if dt > 0:
            speed[i] = np.linalg.norm(np.median(xy[after], axis=0) - np.median(xy[before], axis=0)) / dt
    return speed


def smoothed_extent(times_s: np.ndarray, xy: np.ndarray, window_s: float) -> float:
    """Diagonal of the bounding box of the path after a running median over ``window_s``."""
    half = window_s / 2
    first = np.searchsorted(times_s, times_s - half - 1e-9, side="left")
    last = np.searchsorted(times_s, times_s + half + 1e-9, side="right")
    smooth = np.stack([np.median(xy[a:b], axis=0) for a, b in zip(first, last, strict=True)])
    return float(np.linalg.norm(smooth.max(axis=0) - smooth.min(axis=0)))


def hysteresis(speed: np.ndarray, enter: float, stay: float) -> np.ndarray:
    """Runs of ``speed > stay`` that reach ``speed > enter`` somewhere."""
    weak = speed > stay
    strong = speed > enter
    moving = np.zeros_like(weak)
    for start, stop in _runs(weak):
        if strong[start:stop].any():
            moving[start:stop] = True
    return moving


def fill_short_gaps(moving: np.ndarray, times_s: np.ndarray, min_gap_s: float) -> np.ndarray:
    """Set to moving every static run shorter than ``min_gap_s`` that has moving frames on both sides."""
    moving = moving.copy()
    frame_dt = float(np.median(np.diff(times_s))) if len(times_s) > 1 else 0.0
    for start, stop in _runs(~moving):
        inside = start > 0 and stop < len(moving)
        if inside and times_s[stop - 1] - times_s[start] + frame_dt < min_gap_s:
            moving[start:stop] = True
    return moving


def decide_motion(times_s: np.ndarray, xy: np.ndarray, config: LabelConfig) -> MotionDecision:
    """The motion decision for one track: ``times_s`` (n,) increasing, ``xy`` (n, 2) world ground positions."""
    times_s = np.asarray(times_s, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    n = len(times_s)
    if n == 1:
        return MotionDecision(np.zeros(1, dtype=bool), np.zeros(1), "single_frame")
    speed = windowed_speed(times_s, xy, config.window_s)
    duration = times_s[-1] - times_s[0]
    if duration < config.window_s:
        # The window cannot see past the track: judge its net displacement, first half against second.
        middle = times_s[0] + duration / 2
        early, late = times_s <= middle, times_s >= middle
        displacement = float(np.linalg.norm(np.median(xy[late], axis=0) - np.median(xy[early], axis=0)))
        elapsed = float(np.median(times_s[late]) - np.median(times_s[early]))
        moves = displacement >= config.short_track_displacement_m and displacement > config.moving_speed_mps * elapsed
        return MotionDecision(np.full(n, moves), speed, "short_track")
    if smoothed_extent(times_s, xy, config.window_s) < config.static_track_extent_m:
        return MotionDecision(np.zeros(n, dtype=bool), speed, "static_track")
    moving = hysteresis(speed, config.moving_speed_mps, config.static_speed_mps)
    moving = fill_short_gaps(moving, times_s, config.min_static_gap_s)
    return MotionDecision(moving, speed, "window")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
