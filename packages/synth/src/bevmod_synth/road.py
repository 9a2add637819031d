"""The road: a centreline of straights and circular arcs, and its cross-section.

Everything on the ground is placed and textured in road coordinates ``(s, d)``:
``s`` the arc length along the centreline, ``d`` the signed offset to its left.
Traffic keeps to the right: lanes at ``d < 0`` run towards increasing ``s``.
The map frame is the Mercator frame of the OXTS (x east, y north, z up, the
road surface at z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segment:
    """A piece of centreline: ``length`` metres from ``start`` (x, y) at ``heading`` with constant ``curvature``."""

    start: tuple[float, float]
    heading: float
    length: float
    curvature: float  # 1/m, > 0 turns left; 0 is a straight

    def end(self) -> tuple[tuple[float, float], float]:
        x, y, heading = self.point(np.array([self.length]))
        return (float(x[0]), float(y[0])), float(heading[0])

    def point(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) at local arc length ``s``."""
        x0, y0 = self.start
        k, h0 = self.curvature, self.heading
        heading = h0 + k * s
        if k == 0.0:
            return x0 + s * np.cos(h0), y0 + s * np.sin(h0), heading
        return x0 + (np.sin(heading) - np.sin(h0)) / k, y0 - (np.cos(heading) - np.cos(h0)) / k, heading

    def local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of points relative to this segment, extended beyond its ends."""
        x0, y0 = self.start
        k, h0 = self.curvature, self.heading
        if k == 0.0:
            dx, dy = x - x0, y - y0
            return dx * np.cos(h0) + dy * np.sin(h0), -dx * np.sin(h0) + dy * np.cos(h0)
        cx, cy = x0 - np.sin(h0) / k, y0 + np.cos(h0) / k
        rx, ry = x - cx, y - cy
        heading = np.arctan2(k * rx, -k * ry)
        turned = np.mod(heading - h0 + np.pi, 2 * np.pi) - np.pi
        return turned / k, np.sign(k) * (1.0 / abs(k) - np.hypot(rx, ry))


@dataclass(frozen=True)
class CrossSection:
    """Widths of the strips from the centreline outwards, the same on both sides."""

    lanes: int  # per direction
    lane_width: float
    bike_lane: float  # 0 when there is none
    parking: float  # 0 when there is none
    kerb: float
    pavement: float
    setback: float  # grass between pavement and buildings

    @property
    def lanes_edge(self) -> float:
        return self.lanes * self.lane_width

    @property
    def bike_edge(self) -> float:
        return self.lanes_edge + self.bike_lane

    @property
    def road_edge(self) -> float:
        """The kerb line: the carriageway (lanes, bike lane, parking) ends here."""
        return self.bike_edge + self.parking

    @property
    def pavement_edge(self) -> float:
        return self.road_edge + self.kerb + self.pavement

    @property
    def building_line(self) -> float:
        return self.pavement_edge + self.setback

    def lane_centre(self, lane: int) -> float:
        """|d| of the centre of lane ``lane`` (0 = next to the centreline)."""
        return (lane + 0.5) * self.lane_width


class Road:
    """A centreline of tangent-continuous segments; the first and last extend as straights."""

    def __init__(self, segments: list[Segment], section: CrossSection):
        self.segments = segments
        self.section = section
        self._offsets = np.concatenate([[0.0], np.cumsum([seg.length for seg in segments])])

    @property
    def length(self) -> float:
        return float(self._offsets[-1])

    def pose(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) of the centreline at arc length ``s``."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        index = np.clip(np.searchsorted(self._offsets, s, side="right") - 1, 0, len(self.segments) - 1)
        x, y, heading = np.empty_like(s), np.empty_like(s), np.empty_like(s)
        for i, seg in enumerate(self.segments):
            m = index == i
            if m.any():
                x[m], y[m], heading[m] = seg.point(s[m] - self._offsets[i])
        return x, y, heading

    def place(self, s: np.ndarray | float, d: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) of the point ``d`` left of the centreline at ``s``."""
        x, y, heading = self.pose(s)
        d = np.asarray(d, dtype=np.float64)
        return x - d * np.sin(heading), y + d * np.cos(heading), heading

    def _lane_breaks(self, d: float) -> np.ndarray:
        """Arc length, along the parallel at offset ``d``, at each segment boundary (0 at s = 0)."""
        lengths = [seg.length * (1.0 - seg.curvature * d) for seg in self.segments]
        return np.concatenate([[0.0], np.cumsum(lengths)])

    def lane_u(self, s: np.ndarray | float, d: float) -> np.ndarray:
        """Distance travelled from s = 0 to ``s`` along the parallel at offset ``d`` (longer outside a curve)."""
        s = np.asarray(s, dtype=np.float64)
        breaks = self._lane_breaks(d)
        u = np.interp(s, self._offsets, breaks)
        return np.where(s < 0, s, np.where(s > self.length, breaks[-1] + s - self.length, u))  # straight ends

    def lane_s(self, u: np.ndarray | float, d: float) -> np.ndarray:
        """Inverse of `lane_u`: the centreline's s where the parallel at ``d`` has come ``u`` metres."""
        u = np.asarray(u, dtype=np.float64)
        breaks = self._lane_breaks(d)
        s = np.interp(u, breaks, self._offsets)
        return np.where(u < 0, u, np.where(u > breaks[-1], self.length + u - breaks[-1], s))

    def curvature(self, s: np.ndarray | float) -> np.ndarray:
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        index = np.clip(np.searchsorted(self._offsets, s, side="right") - 1, 0, len(self.segments) - 1)
        return np.array([self.segments[i].curvature for i in index])

    def to_road(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of map points: the segment whose span holds the point's foot and that is nearest."""
        best_s = np.zeros_like(x)
        best_d = np.full_like(x, np.inf)
        last = len(self.segments) - 1
        for i, seg in enumerate(self.segments):
            s, d = seg.local(x, y)
            inside = np.ones(s.shape, dtype=bool)
            if i > 0:
                inside &= s >= 0
            if i < last:
                inside &= s <= seg.length
            better = inside & (np.abs(d) < np.abs(best_d))
            best_s = np.where(better, s + self._offsets[i], best_s)
            best_d = np.where(better, d, best_d)
        return best_s, best_d


def sample_section(rng: np.random.Generator) -> CrossSection:
    """A cross-section like Karlsruhe's streets: one or two lanes a side, often parking, sometimes a bike lane."""
    return CrossSection(
        lanes=int(rng.choice([1, 2], p=[0.65, 0.35])),
        lane_width=float(rng.uniform(3.0, 3.6)),
        bike_lane=float(rng.choice([0.0, 1.5], p=[0.6, 0.4])),
        parking=float(rng.choice([0.0, 2.3], p=[0.3, 0.7])),
        kerb=0.25,
        pavement=float(rng.uniform(2.5, 4.5)),
        setback=float(rng.choice([0.0, rng.uniform(1.0, 5.0)], p=[0.5, 0.5])),
    )


def sample_road(rng: np.random.Generator, length: float, start_heading: float) -> Road:
    """Straights of 40–150 m between arcs of 60–300 m radius turning 15–90 degrees, from the map origin.

    It begins and ends with a straight, the pieces that extend beyond the ends.
    """
    section = sample_section(rng)
    segments: list[Segment] = []
    start, heading, total = (0.0, 0.0), start_heading, 0.0
    straight = True
    while total < length or straight:  # until the last piece added is a straight
        if straight:
            seg = Segment(start, heading, float(rng.uniform(40.0, 150.0)), 0.0)
        else:
            radius = float(rng.uniform(60.0, 300.0))
            angle = float(np.deg2rad(rng.uniform(15.0, 90.0)))
            seg = Segment(start, heading, radius * angle, float(rng.choice([-1.0, 1.0])) / radius)
        segments.append(seg)
        total += seg.length
        start, heading = seg.end()
        straight = not straight
    return Road(segments, section)
