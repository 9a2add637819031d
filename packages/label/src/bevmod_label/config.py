"""`LabelConfig`: every parameter that decides the labels, frozen and stored in the MCAP.

The motion parameters are explained in the package README ("Moving or static").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import LABELLED_CLASSES, OBJECT_TYPES


@dataclass(frozen=True)
class LabelConfig:
    grid: BEVGrid = field(default_factory=BEVGrid)
    classes: tuple[str, ...] = LABELLED_CLASSES  # drawn in the masks and counted in the statistics
    # Motion decision (world-frame ground speed over a centred time window, with hysteresis).
    window_s: float = 1.0  # span of the window the speed is measured over
    moving_speed_mps: float = 1.0  # a run of frames is moving only if its speed exceeds this somewhere ...
    static_speed_mps: float = 0.5  # ... and it extends over every neighbouring frame faster than this
    min_static_gap_s: float = 0.5  # a static stretch shorter than this between moving stretches is moving
    static_track_extent_m: float = 1.0  # a track whose smoothed path fits in this many metres is static throughout
    short_track_displacement_m: float = 0.5  # a track shorter than the window moves only if it covers this much
    near_plane_m: float = 0.1  # the camera's near plane for the field-of-view test and front-view projection
    depth: bool = True  # project each Velodyne scan into camera 2 (/camera/depth), where the drive has scans

    def __post_init__(self) -> None:
        unknown = [c for c in self.classes if c not in OBJECT_TYPES]
        if unknown or not self.classes:
            raise ConfigError(
                f"classes must be a non-empty subset of {', '.join(OBJECT_TYPES)}; got {list(self.classes)}"
            )
        if not self.window_s > 0:
            raise ConfigError(f"window_s must be > 0, got {self.window_s}")
        if not 0 <= self.static_speed_mps <= self.moving_speed_mps:
            raise ConfigError(
                f"need 0 <= static_speed_mps <= moving_speed_mps, got {self.static_speed_mps} and {self.moving_speed_mps}",
                hint="the hysteresis enters 'moving' above moving_speed_mps and leaves it below static_speed_mps",
            )
        for name in ("min_static_gap_s", "static_track_extent_m", "short_track_displacement_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.near_plane_m > 0:
            raise ConfigError(f"near_plane_m must be > 0, got {self.near_plane_m}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["grid"] = self.grid.to_dict()
        d["classes"] = list(self.classes)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LabelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown label configuration keys: {', '.join(unknown)}")
        values = dict(data)
        if "grid" in values:
            values["grid"] = BEVGrid.from_dict(values["grid"])
        if "classes" in values:
            values["classes"] = tuple(values["classes"])
        return cls(**values)
