"""What the eval tests share: the synthetic drives' names, fast timing settings, small checkpoints."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from bevmod_eval import EvalConfig
from bevmod_model import ModelConfig, build_model, save_checkpoint

DRIVES = ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync")
# Small timing runs: the figures are not asserted on, only that they are there.
FAST = EvalConfig(speed_batch_sizes=(1, 2), speed_warmup=1, speed_iterations=1, pipeline_frames=2, shown_min_gap=3)


@dataclass(frozen=True)
class Synthetic:
    kitti: Path
    labels: Path
    flow: Path


def random_checkpoint(path: Path, config: ModelConfig, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    return save_checkpoint(path, build_model(config), config)
