"""The optimiser (Ranger as in the paper, AdamW as the alternative) and the learning-rate schedule.

The schedule is a factor of the base learning rate per optimiser step:

- ``flat_cos`` (the default with Ranger, as its authors train): flat for the
  first 72 % of the steps, then a cosine down to ``min_lr_factor``. RAdam needs
  no warm-up; that is its point.
- ``cosine`` (the default with AdamW): linear warm-up over ``warmup_epochs``,
  then a cosine down to ``min_lr_factor``.
- ``constant``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch.optim import AdamW, Optimizer
from torch.optim.lr_scheduler import LambdaLR

from bevmod_train.ranger import Ranger

if TYPE_CHECKING:
    from bevmod_train.config import TrainConfig

FLAT_FRACTION = 0.72


def build_optimizer(params: list[torch.nn.Parameter], config: TrainConfig) -> Optimizer:
    if config.optimizer == "ranger":
        return Ranger(params, lr=config.lr, weight_decay=config.weight_decay)
    return AdamW(params, lr=config.lr, weight_decay=config.weight_decay)


def lr_factor(schedule: str, total_steps: int, warmup_steps: int, min_factor: float) -> Callable[[int], float]:
    """The learning-rate factor at optimiser step ``step`` (0-based) of ``total_steps``; the last step gets the floor."""

    def cosine(progress: float) -> float:
        return min_factor + (1 - min_factor) * 0.5 * (1 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))

    def factor(step: int) -> float:
        if schedule == "constant":
            return 1.0
        if schedule == "flat_cos":
            flat = FLAT_FRACTION * total_steps
            return 1.0 if step < flat else cosine((step - flat) / max(total_steps - 1 - flat, 1))
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        return cosine((step - warmup_steps) / max(total_steps - 1 - warmup_steps, 1))

    return factor


def build_scheduler(optimizer: Optimizer, config: TrainConfig, steps_per_epoch: int) -> LambdaLR:
    total = config.epochs * steps_per_epoch
    warmup = round(config.warmup_epochs * steps_per_epoch)
    return LambdaLR(optimizer, lr_factor(config.schedule, total, warmup, config.min_lr_factor))
