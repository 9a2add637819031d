"""The motion decision on trajectories whose truth is known: parked, slow, starting from a queue, short, glitched."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.errors import ConfigError
from bevmod_label.config import LabelConfig
from bevmod_label.motion import decide_motion, hysteresis, windowed_speed

CONFIG = LabelConfig()
DT = 0.1036  # KITTI's frame period


def times(n: int) -> np.ndarray:
    return DT * np.arange(n)


def per_frame_speed(xy: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(xy, axis=0), axis=1) / DT


def test_parked_car_with_half_a_metre_per_second_of_jitter_is_static_throughout():
    rng = np.random.default_rng(0)
    xy = np.array([12.0, -3.0]) + rng.normal(0, 0.033, (80, 2))
    assert per_frame_speed(xy).mean() == pytest.approx(0.5, abs=0.1)  # what a one-frame threshold would see
    decision = decide_motion(times(80), xy, CONFIG)
    assert not decision.moving.any()
    assert decision.decided_by == "static_track"


def test_parked_car_with_a_box_glitch_stays_static():
    # Like tracklet 4 of the real drive: one box 0.76 m off, decaying over four frames.
    xy = np.zeros((34, 2))
    xy[5:9, 0] = [0.76, 0.55, 0.33, 0.23]
    assert per_frame_speed(xy).max() > 7
    assert not decide_motion(times(34), xy, CONFIG).moving.any()


def test_slow_cyclist_is_moving_in_every_frame():
    rng = np.random.default_rng(1)
    n = 60
    xy = np.stack([2.0 * times(n), np.zeros(n)], axis=1) + rng.normal(0, 0.05, (n, 2))
    decision = decide_motion(times(n), xy, CONFIG)
    assert decision.moving.all()
    assert np.median(decision.speed_mps) == pytest.approx(2.0, abs=0.2)


def test_walking_pedestrian_is_moving():
    rng = np.random.default_rng(2)
    n = 50
    xy = np.stack([np.zeros(n), 1.1 * times(n)], axis=1) + rng.normal(0, 0.03, (n, 2))
    assert decide_motion(times(n), xy, CONFIG).moving.all()


def test_vehicle_starting_from_a_queue_is_static_then_moving():
    rng = np.random.default_rng(3)
    n, start_s, accel = 100, 4.0, 1.5
    t = times(n)
    run = np.clip(t - start_s, 0, None)
    truth_speed = accel * run
    xy = np.stack([0.5 * accel * run**2, np.zeros(n)], axis=1) + rng.normal(0, 0.03, (n, 2))
    moving = decide_motion(t, xy, CONFIG).moving
    assert moving[truth_speed > 1.0].all()
    # The start is placed where the vehicle starts, not where its speed crosses a threshold: one frame at most off.
    assert (moving != (truth_speed > 0)).sum() <= 1


def test_vehicle_stopping_at_a_light_and_going_again():
    n = 120
    t = times(n)
    speed = np.where((t > 4) & (t < 8), 0.0, 8.0)
    xy = np.stack([np.concatenate([[0], np.cumsum(speed[1:] * DT)]), np.zeros(n)], axis=1)
    moving = decide_motion(t, xy, CONFIG).moving
    stopped = (t > 4.6) & (t < 7.4)  # well inside the stop, beyond half a window from its ends
    assert not moving[stopped].any()
    assert moving[(t < 3.4) | (t > 8.6)].all()


def test_short_tracks_are_decided_as_a_whole():
    t = times(5)  # 0.4 s, shorter than the window
    fast = np.stack([10.0 * t, np.zeros(5)], axis=1)
    still = np.array([[0.0, 0.0], [0.08, -0.05], [0.0, 0.1], [-0.06, 0.0], [0.05, 0.04]])
    assert decide_motion(t, fast, CONFIG).moving.all()
    assert decide_motion(t, fast, CONFIG).decided_by == "short_track"
    assert not decide_motion(t, still, CONFIG).moving.any()
    single = decide_motion(t[:1], fast[:1], CONFIG)
    assert single.decided_by == "single_frame" and not single.moving.any()


def test_windowed_speed_of_constant_acceleration_is_the_speed_at_the_frame():
    t = times(40)
    x = 0.5 * 2.0 * t**2
    speed = windowed_speed(t, np.stack([x, np.zeros_like(x)], axis=1), 1.0)
    inner = slice(6, 34)  # full windows
    np.testing.assert_allclose(speed[inner], 2.0 * t[inner], atol=0.15)


def test_hysteresis_needs_the_high_threshold_somewhere_in_a_run():
    speed = np.array([0, 0.7, 0.8, 0.7, 0, 0.7, 1.2, 0.7, 0.6, 0.2])
    assert hysteresis(speed, enter=1.0, stay=0.5).tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 1, 0]


def test_bad_motion_parameters_are_config_errors():
    with pytest.raises(ConfigError, match="static_speed_mps"):
        LabelConfig(static_speed_mps=2.0, moving_speed_mps=1.0)
    with pytest.raises(ConfigError, match="classes"):
        LabelConfig(classes=("Bus",))
    assert LabelConfig.from_dict(CONFIG.to_dict()) == CONFIG
