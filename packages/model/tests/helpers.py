"""What the model tests share: a light configuration and KITTI's camera."""

from __future__ import annotations

import numpy as np
import torch

from bevmod_core.grid import BEVGrid
from bevmod_core.kitti.calib import scale_projection
from bevmod_model import ModelConfig

KITTI_SIZE = (1242, 375)
# P_rect_02 of the 2011_09_26 calibration as Calibration.P_cam2() gives it (baseline moved into the transform).
KITTI_P = np.array(
    [
        [721.5377, 0.0, 609.5593, 0.0],
        [0.0, 721.5377, 172.854, 0.2163791],
        [0.0, 0.0, 1.0, 0.002745884],
    ]
)
# An awkward grid: 50 x 24 cells, neither a multiple of 32, not square.
ODD_GRID = BEVGrid(x_min=-6.0, x_max=6.0, z_min=0.0, z_max=25.0, cell=0.5)


def light_config(**changes) -> ModelConfig:
    """A narrow network on small frames, quick enough to run every variant in a test."""
    values = {"input_size": (128, 64), "encoder_width": 8, "decoder_widths": (8, 8, 8, 8, 8), "grid": ODD_GRID}
    values.update(changes)
    return ModelConfig(**values)


def projection(size: tuple[int, int], batch: int = 1) -> torch.Tensor:
    """KITTI's P scaled to frames of ``size`` (width, height), as a (batch, 3, 4) tensor."""
    P = torch.from_numpy(scale_projection(KITTI_P, KITTI_SIZE, size)).float()
    return P.expand(batch, 3, 4).clone()


def inputs(
    config: ModelConfig, batch: int = 2, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Random rgb and motion batches and the matching P for ``config``."""
    gen = torch.Generator().manual_seed(seed)
    width, height = config.input_size
    rgb = torch.randn(batch, 3, height, width, generator=gen)
    motion = None
    if config.motion != "none":
        motion = torch.randn(batch, config.motion_channels, height, width, generator=gen)
    return rgb, motion, projection(config.input_size, batch)
