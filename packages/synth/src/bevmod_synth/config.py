"""What a synthetic run makes: the frozen `SynthConfig`, checked on construction."""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from typing import Any

from bevmod_core.errors import ConfigError

FULL_SIZE = (1242, 375)  # S_rect_02 of the 2011_09_26 calibration
DATE = "2011_09_26"  # the calibration's date folder; drives are named after it
# Camera 2 sees 81 degrees of the turn at any image size (its focal length scales with the width); the Velodyne
# sits 0.27 m behind it, so 110 degrees hold every return that projects into the image, with margin.
CAMERA_VELODYNE_FOV = 110.0


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic run: ``drives`` drives of ``frames`` frames each, fully decided by ``seed``."""

    drives: int = 2
    frames: int = 40
    seed: int = 0
    image_size: tuple[int, int] = FULL_SIZE  # (width, height) of the written images
    write_velodyne: bool = True
    # Degrees of the Velodyne's turn recorded, centred ahead where camera 2 looks: 360 is KITTI's full turn; the
    # chain's drives take `CAMERA_VELODYNE_FOV`, all of the scan that camera-2 depth labels use, at a third of its cost.
    velodyne_fov: float = 360.0
    write_flow: bool = False
    annotation_noise: float = 1.0  # scale of KITTI-like tracklet noise; 0 writes the truth
    first_drive: int = 1  # number of the first drive folder (``..._drive_0001_sync``)

    def __post_init__(self) -> None:
        if not 1 <= self.drives <= 999:
            raise ConfigError(f"drives must be 1..999, got {self.drives}")
        if not 2 <= self.frames <= 10000:
            raise ConfigError(f"frames must be 2..10000, got {self.frames}", hint="a drive needs a frame pair")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        w, h = self.image_size
        if not (16 <= w <= 4 * FULL_SIZE[0] and 16 <= h <= 4 * FULL_SIZE[1]):
            raise ConfigError(f"image size {w}x{h} is out of range 16x16..{4 * FULL_SIZE[0]}x{4 * FULL_SIZE[1]}")
        if not 1.0 <= self.velodyne_fov <= 360.0:  # below a degree a few azimuth steps, or none, would be recorded
            raise ConfigError(f"velodyne field of view must be 1..360 degrees, got {self.velodyne_fov}")
        if not 0.0 <= self.annotation_noise <= 10.0:
            raise ConfigError(f"annotation noise must be in 0..10, got {self.annotation_noise}")
        if self.first_drive < 1 or self.first_drive + self.drives - 1 > 9999:
            raise ConfigError(
                f"drive numbers {self.first_drive}..{self.first_drive + self.drives - 1} do not fit 0001..9999"
            )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        return d

    def drive_numbers(self) -> list[int]:
        return list(range(self.first_drive, self.first_drive + self.drives))


def parse_size(text: str) -> tuple[int, int]:
    """``"621x188"`` to ``(621, 188)``; anything else is a `ConfigError`."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match:
        raise ConfigError(f"size {text!r} is not WIDTHxHEIGHT", hint="e.g. --size 621x188")
    return int(match.group(1)), int(match.group(2))
