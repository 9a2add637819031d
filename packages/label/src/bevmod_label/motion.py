"""Moving or static: a decision per object and frame from the object's world-frame trajectory.

Pure functions of (times, positions) so they can be tested without a drive.
The rules, in the order they apply (README, "Moving or static"):

1. A track of one frame carries no motion evidence: static (``single_frame``).
2. A track shorter than the window is decided as a whole: moving iff it covers
   ``short_track_displacement_m`` at more than ``moving_speed_mps`` (``short_track``).
3. A track whose smoothed path fits in ``static_track_extent_m``, and covers
   that at less than ``static_speed_mps`` over the track's duration, is static
   throughout, however much its boxes jitter frame to frame (``static_track``).
4. Otherwise each frame gets a windowed speed: the distance between the median
   position of the half-window before it and of the half-window after it,
   over the time between their median times. Medians ignore a few glitched
   boxes; for constant acceleration the estimate is the speed at the frame.
   Hysteresis as in Canny's edge linking: a run of frames faster than
   ``static_speed_mps`` is moving if it is faster than ``moving_speed_mps``
   somewhere; static gaps shorter than ``min_static_gap_s`` between moving
   runs are filled; each start and stop is then moved to where a uniformly
   accelerating fit of the positions around it puts it, and a stop (start)
   in the first (last) second of the track is found by the same fit
   (``window``).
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
    (both include it). Within half a window of a track's ends a half would be
    cut short, which amplifies the noise; there the speed of the nearest frame
    with a whole window is used instead.
    """
    n = len(times_s)
    first, last = _window_bounds(times_s, window_s)
    own = np.arange(n)
    dt = _medians(times_s, own, last) - _medians(times_s, first, own + 1)
    displacement = np.linalg.norm(_medians(xy, own, last) - _medians(xy, first, own + 1), axis=1)
    speed = np.where(dt > 0, displacement / np.where(dt > 0, dt, 1.0), 0.0)
    half = window_s / 2
    whole = np.flatnonzero((times_s - times_s[0] >= half - 1e-6) & (times_s[-1] - times_s >= half - 1e-6))
    if len(whole):
        speed[: whole[0]] = speed[whole[0]]
        speed[whole[-1] + 1 :] = speed[whole[-1]]
    return speed


def smoothed_extent(times_s: np.ndarray, xy: np.ndarray, window_s: float) -> float:
    """Diagonal of the bounding box of the path after a running median over ``window_s``."""
    first, last = _window_bounds(times_s, window_s)
    smooth = _medians(xy, first, last)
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


def refine_boundaries(times_s: np.ndarray, xy: np.ndarray, moving: np.ndarray, span_s: float) -> np.ndarray:
    """Place each start and stop of a motion where a uniformly accelerating model says it happens.

    The windowed speed crosses a threshold a few frames after a vehicle starts
    (or before it stops). Around each boundary between a static and a moving
    run, the positions within ``span_s`` on each side are projected on the
    direction of motion and fitted with ``s(t) = c · max(0, t - t0)²`` (at rest,
    then accelerating; mirrored in time for a stop); frames past ``t0`` are
    moving. Where the fit has nothing to stand on (fewer than two frames on a
    side, no motion), the boundary stays.
    """
    moving = moving.copy()
    n = len(moving)
    for start, stop in _runs(moving):
        for boundary, rest, motion in ((start, -1, 1), (stop - 1, 1, -1)):
            # rest side: the static frames beyond the boundary; motion side: the run's frames from it
            if not 0 <= boundary + rest < n:
                continue
            rest_idx = _side(times_s, moving, boundary + rest, rest, span_s, want=False)
            move_idx = _side(times_s, moving, boundary, motion, span_s, want=True)
            if len(rest_idx) < 2 or len(move_idx) < 2:
                continue
            t0 = _fit_start(times_s, xy, rest_idx, move_idx, forward=motion > 0)
            if t0 is None:
                continue
            idx = np.concatenate([rest_idx, move_idx])
            moving[idx] = times_s[idx] > t0 if motion > 0 else times_s[idx] < t0
    return moving


def motion_at_track_ends(
    times_s: np.ndarray, xy: np.ndarray, moving: np.ndarray, span_s: float, min_displacement_m: float
) -> np.ndarray:
    """Find a stop that ends just after the track begins, or a start just before it ends.

    The speed within half a window of a track's ends is the nearest whole
    window's, which hides a vehicle that comes to rest in the first second
    of its track. Where a track begins (ends) static, the static frames within
    ``span_s`` are fitted with a uniform deceleration to rest (acceleration
    from rest); if the fitted motion covers ``min_displacement_m`` the frames
    before (after) the fitted moment are moving.
    """
    moving = moving.copy()
    n = len(moving)
    for end, step in ((0, 1), (n - 1, -1)):
        if moving[end]:
            continue
        idx = _side(times_s, moving, end, step, span_s, want=False)
        if len(idx) < 4:
            continue
        ordered = idx if step > 0 else idx[::-1]  # from the track's end inwards
        p_rest = np.median(xy[ordered[len(ordered) // 2 :]], axis=0)
        direction = xy[ordered[0]] - p_rest
        length = float(np.linalg.norm(direction))
        if length < 1e-6:
            continue
        t = times_s[idx]
        s = (xy[idx] - p_rest) @ (direction / length)
        candidates = np.linspace(t.min(), t.max(), 8 * len(idx) + 1)
        g = np.clip(-step * (t[None, :] - candidates[:, None]), 0, None) ** 2  # motion on the end's side of t0
        norm = (g * g).sum(axis=1)
        c = np.where(norm > 0, (g * s).sum(axis=1) / np.where(norm > 0, norm, 1), 0)
        residual = ((s[None, :] - c[:, None] * g) ** 2).sum(axis=1)
        residual[(norm <= 0) | (c <= 0)] = np.inf
        best = int(np.argmin(residual))
        if not np.isfinite(residual[best]) or c[best] * g[best].max() < min_displacement_m:
            continue
        t0 = candidates[best]
        moving[idx] = t < t0 if step > 0 else t > t0
    return moving


def _side(times_s: np.ndarray, moving: np.ndarray, i: int, step: int, span_s: float, want: bool) -> np.ndarray:
    """Indices from ``i`` in direction ``step`` while the state is ``want`` and within ``span_s`` of frame ``i``."""
    out = []
    j = i
    while 0 <= j < len(moving) and moving[j] == want and abs(times_s[j] - times_s[i]) <= span_s + 1e-9:
        out.append(j)
        j += step
    return np.array(sorted(out), dtype=int)


def _fit_start(
    times_s: np.ndarray, xy: np.ndarray, rest_idx: np.ndarray, move_idx: np.ndarray, forward: bool
) -> float | None:
    """Least-squares ``t0`` of ``s = c · max(0, ±(t - t0))²`` over the rest and motion frames, or None."""
    p_rest = np.median(xy[rest_idx], axis=0)
    far = move_idx[-1] if forward else move_idx[0]
    direction = xy[far] - p_rest
    length = float(np.linalg.norm(direction))
    if length < 1e-6:
        return None
    idx = np.concatenate([rest_idx, move_idx])
    t = times_s[idx]
    s = (xy[idx] - p_rest) @ (direction / length)
    sign = 1.0 if forward else -1.0
    candidates = np.linspace(t.min(), t.max(), 8 * len(idx) + 1)
    g = np.clip(sign * (t[None, :] - candidates[:, None]), 0, None) ** 2  # (candidates, frames)
    norm = (g * g).sum(axis=1)
    ok = norm > 0
    c = np.where(ok, (g * s).sum(axis=1) / np.where(ok, norm, 1), 0)
    residual = ((s[None, :] - c[:, None] * g) ** 2).sum(axis=1)
    residual[~ok | (c <= 0)] = np.inf
    best = int(np.argmin(residual))
    return float(candidates[best]) if np.isfinite(residual[best]) else None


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
    extent = smoothed_extent(times_s, xy, config.window_s)
    if extent < config.static_track_extent_m and extent / duration < config.static_speed_mps:
        return MotionDecision(np.zeros(n, dtype=bool), speed, "static_track")
    moving = hysteresis(speed, config.moving_speed_mps, config.static_speed_mps)
    moving = fill_short_gaps(moving, times_s, config.min_static_gap_s)
    moving = refine_boundaries(times_s, xy, moving, config.window_s)
    moving = motion_at_track_ends(times_s, xy, moving, config.window_s, config.short_track_displacement_m)
    return MotionDecision(moving, speed, "window")


def _window_bounds(times_s: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, [first, last) of the frames within ``window_s / 2`` of it."""
    half = window_s / 2
    first = np.searchsorted(times_s, times_s - half - 1e-9, side="left")
    last = np.searchsorted(times_s, times_s + half + 1e-9, side="right")
    return first, last


def _medians(values: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Row i: the median of ``values[first[i]:last[i]]`` along the first axis (all rows at once)."""
    width = int((last - first).max())
    idx = first[:, None] + np.arange(width)[None, :]
    outside = idx >= last[:, None]
    gathered = values[np.minimum(idx, len(values) - 1)].astype(np.float64)
    gathered[outside] = np.nan
    return np.nanmedian(gathered, axis=1)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
