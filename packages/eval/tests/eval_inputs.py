"""What the eval tests share: the synthetic drives' names, fast timing settings, small checkpoints."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch

from bevmod_eval import EvalConfig
from bevmod_model import ModelConfig, build_model, save_checkpoint

DRIVES = ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync")
# Small timing runs: the figures are not asserted on, only that they are there.
FAST = EvalConfig(speed_batch_sizes=(1, 2), speed_warmup=1, speed_iterations=1, pipeline_frames=2, shown_min_gap=3)
# For tests about what is scored: the least timing, no predictions.mcap.
QUICK = EvalConfig(speed_batch_sizes=(1,), speed_warmup=0, speed_iterations=1, pipeline_frames=1, predictions=False)


@dataclass(frozen=True)
class Synthetic:
    kitti: Path
    labels: Path
    flow: Path


def small(config: ModelConfig) -> ModelConfig:
    """A network of the ``tiny`` preset shrunk further (input 128x48, encoders 16 wide), on the same 0.5 m grid."""
    return dataclasses.replace(config, input_size=(128, 48), encoder_width=16)


def random_checkpoint(path: Path, config: ModelConfig, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    return save_checkpoint(path, build_model(config), config)
