"""What the eval tests share: the synthetic drives' names, fast timing settings, small checkpoints.

The checkpoints are made with the model package alone (eval depends on core,
model and flow, not on train): random weights, and where a test needs what a
training run records, a `TrainingRecord` written by hand.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch

from bevmod_core.grid import BEVGrid
from bevmod_eval import EvalConfig
from bevmod_model import ModelConfig, TrainingRecord, build_model, save_checkpoint

DRIVES = ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync")
# Small timing runs: the figures are not asserted on, only that they are there. In torch: what `--runtime auto`
# chooses and scores beside is test_runtime_report.py's, and an export per checkpoint would take most of the time.
FAST = EvalConfig(speed_batch_sizes=(1, 2), speed_warmup=1, speed_iterations=1, pipeline_frames=2, shown_min_gap=3,
                  runtime="torch")  # fmt: skip
# For tests about what is scored: the least timing, no predictions.mcap, one precision.
QUICK = EvalConfig(
    speed_batch_sizes=(1,), speed_warmup=0, speed_iterations=1, pipeline_frames=1, predictions=False,
    compare_precisions=("fp32",), runtime="torch",
)  # fmt: skip
# The paper's three configurations, as (motion, head, view transform).
VARIANTS = {
    "flow": ("flow", "bev", "learned"),
    "rgb_prev": ("rgb_prev", "bev", "learned"),
    "front": ("flow", "front", "none"),
}


@dataclass(frozen=True)
class Synthetic:
    kitti: Path
    labels: Path
    flow: Path


def small(variant: str) -> ModelConfig:
    """A small network (input 128x48, encoders 16 wide) on the tiny preset's 0.5 m grid."""
    motion, head, view = VARIANTS[variant]
    return ModelConfig(motion=motion, head=head, view_transform=view, input_size=(128, 48), grid=BEVGrid(cell=0.5),
                       encoder_width=16, decoder_widths=(64, 32, 16, 16, 8))  # fmt: skip


def random_checkpoint(path: Path, config: ModelConfig, seed: int = 0, record: TrainingRecord | None = None) -> Path:
    torch.manual_seed(seed)
    return save_checkpoint(path, build_model(config), config, record)


def with_grid_cell(config: ModelConfig, cell: float) -> ModelConfig:
    return dataclasses.replace(config, grid=dataclasses.replace(config.grid, cell=cell))
