"""Flow as colour with the Middlebury colour wheel (Baker et al., IJCV 2011), for figures and previews.

Direction is hue and magnitude is saturation: zero flow is white, flow at
the normalising radius is the fully saturated wheel colour (right red,
down yellow, left cyan, up blue-violet), beyond it the colour is darkened
by a quarter. Unknown flow (not finite or beyond 1e9) is black.
"""

from __future__ import annotations

import numpy as np

from bevmod_flow.middlebury import known_flow

# Hue segments of the wheel: red-yellow, yellow-green, green-cyan, cyan-blue, blue-magenta, magenta-red.
SEGMENTS = (("RY", 15), ("YG", 6), ("GC", 4), ("CB", 11), ("BM", 13), ("MR", 6))


def colour_wheel() -> np.ndarray:
    """The wheel's 55 colours, (55, 3) float in [0, 255], going from red through yellow, green, cyan, blue, magenta."""
    columns = []
    # For each segment: the channel that ramps, its direction, and the channel held at 255.
    ramps = {"RY": (1, +1, 0), "YG": (0, -1, 1), "GC": (2, +1, 1), "CB": (1, -1, 2), "BM": (0, +1, 2), "MR": (2, -1, 0)}
    for name, length in SEGMENTS:
        ramp_channel, direction, full_channel = ramps[name]
        block = np.zeros((length, 3))
        block[:, full_channel] = 255
        step = np.floor(255 * np.arange(length) / length)
        block[:, ramp_channel] = step if direction > 0 else 255 - step
        columns.append(block)
    return np.concatenate(columns)


def flow_to_rgb(flow: np.ndarray, max_flow: float | None = None) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a flow field (H, W, 2); magnitudes are divided by ``max_flow``
    (default: the largest known magnitude in the field) so that it maps to the wheel's rim."""
    flow = np.asarray(flow, dtype=np.float64)
    known = known_flow(flow)
    u = np.where(known, flow[..., 0], 0.0)
    v = np.where(known, flow[..., 1], 0.0)
    radius = np.hypot(u, v)
    if max_flow is None:
        max_flow = float(radius.max()) if radius.size else 0.0
    scale = max_flow if max_flow > 0 else 1.0
    u, v, radius = u / scale, v / scale, radius / scale

    wheel = colour_wheel() / 255
    n = len(wheel)
    angle = np.arctan2(-v, -u) / np.pi  # in [-1, 1]; -1 and 1 both mean "right" and meet at the wheel's seam
    position = (angle + 1) / 2 * (n - 1)
    k0 = np.floor(position).astype(int)
    k1 = (k0 + 1) % n
    f = (position - k0)[..., None]
    colour = (1 - f) * wheel[k0] + f * wheel[k1]
    inside = (radius <= 1)[..., None]
    colour = np.where(inside, 1 - radius[..., None] * (1 - colour), colour * 0.75)
    rgb = np.floor(255 * colour).astype(np.uint8)
    rgb[~known] = 0
    return rgb
