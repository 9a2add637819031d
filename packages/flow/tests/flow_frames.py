"""A frame source for tests: drives of a smooth random texture sliding by a known shift per frame.

Picklable and deterministic, so the stage's worker processes open their own
copy and see the same images; the true flow of every pair is the shift.
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class Key:
    drive: str
    frame: int
    timestamp_ns: int
    has_image: bool


@dataclass(frozen=True)
class SlidingTexture:
    drives: dict[str, int] = field(
        default_factory=lambda: {"2011_09_26_drive_0001_sync": 7, "2011_09_26_drive_0002_sync": 5}
    )
    size: tuple[int, int] = (64, 48)  # W, H
    shift: tuple[float, float] = (1.5, -0.5)  # pixels per frame, (u, v)
    artifact_id: str = "labels-aaaa"
    missing: frozenset[tuple[str, int]] = frozenset()  # (drive, frame) without an image

    @property
    def frames(self) -> list[Key]:
        return [
            Key(drive, frame, frame * 100_000_000, (drive, frame) not in self.missing)
            for drive, count in sorted(self.drives.items())
            for frame in range(count)
        ]

    def image(self, drive: str, frame: int) -> np.ndarray:
        width, height = self.size
        texture = _texture(sorted(self.drives).index(drive), width + 64, height + 64)
        # The content moves by +shift per frame: sample the texture at (x, y) - frame * shift.
        dx, dy = frame * self.shift[0], frame * self.shift[1]
        warp = np.float32([[1, 0, 32 - dx], [0, 1, 32 - dy]])
        return cv2.warpAffine(texture, warp, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)

    def __enter__(self) -> SlidingTexture:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def _texture(seed: int, width: int, height: int) -> np.ndarray:
    noise = np.random.default_rng(seed).uniform(0, 255, (height // 4, width // 4, 3)).astype(np.float32)
    smooth = cv2.GaussianBlur(cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC), (0, 0), 1.5)
    return np.clip(smooth, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class DyingTexture(SlidingTexture):
    """A source whose process is killed (as by the system running out of memory) when it decodes ``die_at``."""

    die_at: tuple[str, int] = ("2011_09_26_drive_0002_sync", 3)

    def image(self, drive: str, frame: int) -> np.ndarray:
        if (drive, frame) == self.die_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return super().image(drive, frame)
