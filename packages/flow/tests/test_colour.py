"""The Middlebury colour wheel: its 55 colours, and what directions and magnitudes map to."""

from __future__ import annotations

import numpy as np

from bevmod_flow import flow_to_rgb
from bevmod_flow.colour import colour_wheel


def test_wheel_has_the_middlebury_segments():
    wheel = colour_wheel()
    assert wheel.shape == (15 + 6 + 4 + 11 + 13 + 6, 3)
    # Segment starts: red, yellow, green, cyan, blue, magenta.
    starts = {0: (255, 0, 0), 15: (255, 255, 0), 21: (0, 255, 0), 25: (0, 255, 255), 36: (0, 0, 255), 49: (255, 0, 255)}
    for index, colour in starts.items():
        np.testing.assert_array_equal(wheel[index], colour)
    assert (wheel.max(axis=1) == 255).all()  # every wheel colour is fully saturated
    assert np.abs(np.diff(wheel, axis=0)).max() <= 64  # and each step is small: the hue is continuous


def _colour(u, v, max_flow=1.0):
    return tuple(int(c) for c in flow_to_rgb(np.array([[[u, v]]], np.float32), max_flow)[0, 0])


def test_directions_map_to_their_hues():
    assert _colour(0, 0) == (255, 255, 255)
    assert _colour(1, 0) == (255, 0, 0)  # right: red
    assert _colour(-1, 0) == (0, 209, 255)  # left: cyan
    r, g, b = _colour(0, 1)  # down: yellow-orange
    assert r == 255 and g > 200 and b == 0
    r, g, b = _colour(0, -1)  # up: blue-violet
    assert b == 255 and g == 0 and r < 128


def test_magnitude_is_saturation_and_the_field_is_normalised_by_its_largest_flow():
    half = _colour(0.5, 0)
    assert half[0] == 255 and half[1] == half[2] and 120 < half[1] < 135  # halfway from white to red
    beyond = _colour(2, 0)
    assert beyond == (191, 0, 0)  # past the rim: darkened by a quarter
    field = np.array([[[4, 0], [2, 0]]], np.float32)
    assert tuple(flow_to_rgb(field)[0, 0]) == (255, 0, 0)  # the largest flow reaches the rim


def test_unknown_flow_is_black_and_ignored_by_the_normalisation():
    field = np.array([[[1e10, 0], [np.nan, 0], [2, 0]]], np.float32)
    rgb = flow_to_rgb(field)
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 3, 3)
    assert (rgb[0, :2] == 0).all() and tuple(rgb[0, 2]) == (255, 0, 0)
