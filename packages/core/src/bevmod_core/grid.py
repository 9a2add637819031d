"""The BEV grid: one value object for extent and cell size, stored in every artifact.

BEV is the camera-2 xz-plane (x right, z forward). The grid is an image:
row 0 is the far edge (z_max), the last row touches the ego (z_min), and
columns grow with x, so the ego sits at the bottom centre.

`GridResampler` moves boolean layers from one grid onto a coarser one (the
labels' grid onto a model's): the coarse grid must be a coarsening of the fine
one (cells a whole multiple, edges on fine-cell edges, inside its extent), and
a coarse cell is set where at least half of its fine cells are. Anything else
is refused rather than interpolated.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from bevmod_core.errors import ConfigError


@dataclass(frozen=True)
class BEVGrid:
    x_min: float = -25.0
    x_max: float = 25.0
    z_min: float = 0.0
    z_max: float = 50.0
    cell: float = 0.25

    def __post_init__(self) -> None:
        if not (self.cell > 0 and self.x_max > self.x_min and self.z_max > self.z_min):
            raise ConfigError(f"invalid BEV grid {self}: need cell > 0, x_max > x_min, z_max > z_min")
        for name, span in (("lateral", self.x_max - self.x_min), ("forward", self.z_max - self.z_min)):
            n = span / self.cell
            if abs(n - round(n)) > 1e-6:
                raise ConfigError(f"BEV grid {name} extent {span} m is not a whole number of {self.cell} m cells")

    @property
    def rows(self) -> int:
        return round((self.z_max - self.z_min) / self.cell)

    @property
    def cols(self) -> int:
        return round((self.x_max - self.x_min) / self.cell)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def symmetric(self) -> bool:
        """Whether mirroring x -> -x (a horizontal flip of the camera's world) maps the grid onto itself."""
        return abs(self.x_min + self.x_max) <= 1e-9

    def to_pixel(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (col, row) pixel coordinates of metric points; cell (r, c) spans [c, c+1) x [r, r+1)."""
        col = (np.asarray(x, dtype=np.float64) - self.x_min) / self.cell
        row = (self.z_max - np.asarray(z, dtype=np.float64)) / self.cell
        return col, row

    def to_metric(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of `to_pixel`: metric (x, z) of continuous pixel coordinates."""
        x = self.x_min + np.asarray(col, dtype=np.float64) * self.cell
        z = self.z_max - np.asarray(row, dtype=np.float64) * self.cell
        return x, z

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) of every cell centre, each of shape (rows, cols)."""
        cols, rows = np.meshgrid(np.arange(self.cols) + 0.5, np.arange(self.rows) + 0.5)
        return self.to_metric(cols, rows)

    def contains(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        x, z = np.asarray(x), np.asarray(z)
        return (x >= self.x_min) & (x < self.x_max) & (z >= self.z_min) & (z < self.z_max)

    def range_bins(self, step: float = 10.0) -> list[tuple[float, float]]:
        """Forward-distance bins [(0, 10), (10, 20), ...] covering the grid."""
        edges = np.arange(self.z_min, self.z_max + 1e-9, step)
        if edges[-1] < self.z_max - 1e-9:
            edges = np.append(edges, self.z_max)
        return [(float(a), float(b)) for a, b in itertools.pairwise(edges)]

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BEVGrid:
        try:
            return cls(**{k: float(data[k]) for k in ("x_min", "x_max", "z_min", "z_max", "cell")})
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"invalid BEV grid record {data!r}: {exc}") from None


class GridResampler:
    """Maps boolean layers on ``source`` (e.g. the labels' grid) onto ``target`` (a model's) by majority of area."""

    def __init__(self, source: BEVGrid, target: BEVGrid):
        self.source, self.target = source, target
        factor = target.cell / source.cell
        col0 = (target.x_min - source.x_min) / source.cell
        row0 = (source.z_max - target.z_max) / source.cell
        whole = all(abs(v - round(v)) < 1e-6 for v in (factor, col0, row0))
        self.factor, self.col0, self.row0 = round(factor), round(col0), round(row0)
        inside = (
            whole
            and self.factor >= 1
            and self.col0 >= 0
            and self.row0 >= 0
            and self.col0 + target.cols * self.factor <= source.cols
            and self.row0 + target.rows * self.factor <= source.rows
        )
        if not inside:
            raise ConfigError(
                f"the BEV grid {target} is not a coarsening of the grid {source}",
                hint="use cells that are a whole multiple of the label cell, edges on label-cell edges, inside the "
                "labels' extent; or label with the model's grid",
            )

    def __call__(self, layer: np.ndarray) -> np.ndarray:
        """bool (source rows, cols) -> bool (target rows, cols)."""
        if self.source == self.target:
            return np.asarray(layer, bool)
        f, rows, cols = self.factor, self.target.rows, self.target.cols
        window = np.asarray(layer)[self.row0 : self.row0 + rows * f, self.col0 : self.col0 + cols * f]
        return window.reshape(rows, f, cols, f).mean(axis=(1, 3)) >= 0.5
