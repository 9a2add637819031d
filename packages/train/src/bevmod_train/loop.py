"""The training loop: epochs of optimiser steps, a validation pass after each, checkpoints from rank 0."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from bevmod_core.progress import Progress
from bevmod_model import BEVModNet, TrainingRecord, save_checkpoint
from bevmod_model.mirror import flip_averaged, mirrored_inputs
from bevmod_train.config import TrainConfig
from bevmod_train.distributed import Processes, sum_over_processes
from bevmod_train.loss import DepthLoss, WeightedBCE, soft_dice_loss
from bevmod_train.metrics import IoUCounter
from bevmod_train.progress import show_status
from bevmod_train.records import drives_in_words, write_metrics
from bevmod_train.sampler import EpochSampler
from bevmod_train.state import random_states, save_state


@dataclass
class Parts:
    """Everything the loop works with, built by `bevmod_train.run.train`."""

    config: TrainConfig
    net: BEVModNet  # the network itself; `model` is it, or its DDP wrapper
    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler
    criterion: WeightedBCE
    depth_loss: DepthLoss | None  # LiDAR depth supervision of the lift's depth net (variant "depth")
    sampler: EpochSampler
    train_loader: DataLoader
    val_loader: DataLoader
    processes: Processes
    amp_dtype: torch.dtype | None
    memory_format: torch.memory_format  # the network's and its input images' (bevmod_model.runtime.memory_format)
    run_dir: Path
    record: TrainingRecord  # what every checkpoint of the run says about it; epoch, metrics, threshold added per epoch
    log: Callable[[str], None]
    progress: Progress
    history: list[dict[str, Any]] = field(default_factory=list)
    # The epoch whose checkpoint is best.pt: the highest validation moving IoU at its chosen threshold.
    best: dict[str, Any] = field(default_factory=lambda: {"epoch": None, "val_moving_iou_at_threshold": None})


def fit(p: Parts, start_epoch: int) -> str:
    """Train epochs ``start_epoch`` .. ``config.epochs - 1``; returns "completed" or why it stopped."""
    device, world = p.processes.device, p.processes.world
    if start_epoch and (stopped := early_stop(p, start_epoch)) is not None:  # a resumed run that had stopped
        return stopped
    for epoch in range(start_epoch, p.config.epochs):
        p.sampler.set_epoch(epoch)
        key, started, loss_sum, steps = f"epoch {epoch + 1}", time.perf_counter(), 0.0, len(p.train_loader)
        p.progress.start(key, f"epoch {epoch + 1}/{p.config.epochs}", steps)
        for step, batch in enumerate(p.train_loader):
            batch = to_device(batch, device, p.memory_format)
            with autocast(device, p.amp_dtype):
                logits, depth_logits = p.model(batch["rgb"], batch.get("motion"), batch["P"], with_depth=True)
                loss = p.criterion(logits, batch["target"], batch.get("cell_weight"))
                if p.config.dice_weight > 0:
                    loss = loss + p.config.dice_weight * soft_dice_loss(logits, batch["target"])
                if p.depth_loss is not None and depth_logits is not None:
                    loss = loss + p.config.depth_weight * p.depth_loss(depth_logits, batch["depth"])
            # Every process sees the mean loss, so all stop together on a non-finite one, before backward.
            mean_loss = loss.detach().clone()
            sum_over_processes([mean_loss], p.processes)
            value = mean_loss.item() / world
            if not math.isfinite(value):
                return stop(p, f"non-finite training loss ({value}) at epoch {epoch + 1} step {step + 1}")
            p.optimizer.zero_grad(set_to_none=True)
            p.scaler.scale(loss).backward()
            if p.config.grad_clip_norm > 0:
                p.scaler.unscale_(p.optimizer)  # clip the true gradients, not the scaled ones
                torch.nn.utils.clip_grad_norm_(p.model.parameters(), p.config.grad_clip_norm)
            p.scaler.step(p.optimizer)
            p.scaler.update()
            p.scheduler.step()
            loss_sum += value
            seconds = time.perf_counter() - started
            samples_per_s = (step + 1) * batch["rgb"].shape[0] * world / seconds
            p.progress.advance(key)
            show_status(p.progress, key, f"loss {value:.4f}  {samples_per_s:.1f} samples/s")
        val, val_flipped = evaluate(p)
        if not math.isfinite(val.loss()):
            return stop(p, f"non-finite validation loss after epoch {epoch + 1}")
        moving_iou, static_iou = val.iou()
        decision = Decision.choose(val, val_flipped)
        p.history.append(
            {
                "epoch": epoch + 1,
                "train_loss": loss_sum / steps,
                "val_loss": val.loss(),
                "val_moving_iou": moving_iou,
                "val_static_iou": static_iou,
                **decision.metrics(),
                "lr": p.scheduler.get_last_lr()[0],
                "samples_per_s": samples_per_s,
                "seconds": time.perf_counter() - started,
            }
        )
        p.log(
            f"epoch {epoch + 1}/{p.config.epochs}: train loss {loss_sum / steps:.4f}, val loss {val.loss():.4f}, "
            f"val moving IoU {_text(moving_iou)} ({decision.text()}), static IoU {_text(static_iou)}, "
            f"{samples_per_s:.1f} samples/s"
        )
        best = p.best["val_moving_iou_at_threshold"]
        improved = decision.moving_iou is not None and (best is None or decision.moving_iou > best)
        if improved or p.best["epoch"] is None:  # the first epoch always makes best.pt, so a finished run has one
            p.best = {"epoch": epoch + 1, "val_moving_iou_at_threshold": decision.moving_iou,
                      "val_flip_average": decision.flip_average}  # fmt: skip
        if p.processes.is_main:
            save_epoch(p, epoch + 1, improved=p.best["epoch"] == epoch + 1)
        if (stopped := early_stop(p, epoch + 1)) is not None:
            p.log(stopped)
            return stopped
    return "completed"


@dataclass(frozen=True)
class Decision:
    """How an epoch's checkpoint decides: the threshold with the best validation moving IoU, without flip averaging
    and with it (where measured), and the better of the two."""

    threshold: float
    moving_iou: float | None
    flip_average: bool
    other_threshold: float | None  # the best threshold of the other flip setting (None: not measured)
    plain_moving_iou: float | None
    flip_moving_iou: float | None

    @classmethod
    def choose(cls, plain: IoUCounter, flipped: IoUCounter | None) -> Decision:
        plain_threshold, plain_iou = plain.score_histogram(0).best_threshold()
        if flipped is None:
            return cls(plain_threshold, plain_iou, False, None, plain_iou, None)
        flip_threshold, flip_iou = flipped.score_histogram(0).best_threshold()
        if flip_iou is not None and (plain_iou is None or flip_iou > plain_iou):  # a tie keeps the cheaper one
            return cls(flip_threshold, flip_iou, True, plain_threshold, plain_iou, flip_iou)
        return cls(plain_threshold, plain_iou, False, flip_threshold, plain_iou, flip_iou)

    def metrics(self) -> dict[str, Any]:
        return {
            "val_threshold": self.threshold,
            "val_moving_iou_at_threshold": self.moving_iou,
            "val_flip_average": self.flip_average,
            "val_other_threshold": self.other_threshold,
            "val_plain_moving_iou_at_threshold": self.plain_moving_iou,
            "val_flip_moving_iou_at_threshold": self.flip_moving_iou,
        }

    def text(self) -> str:
        chosen = f"{_text(self.moving_iou)} at threshold {self.threshold:.2f}"
        if self.other_threshold is None:
            return chosen
        other = self.plain_moving_iou if self.flip_average else self.flip_moving_iou
        with_or_without = ("with", "without") if self.flip_average else ("without", "with")
        return (f"{chosen} {with_or_without[0]} flip averaging, {_text(other)} at {self.other_threshold:.2f} "
                f"{with_or_without[1]}")  # fmt: skip


def early_stop(p: Parts, epochs_done: int) -> str | None:
    """Why the run stops before its last epoch (``patience`` epochs without a better one), or None."""
    if not p.config.patience or p.best["epoch"] is None or epochs_done >= p.config.epochs:
        return None
    if epochs_done - p.best["epoch"] < p.config.patience:
        return None
    return f"early stop after epoch {epochs_done}: no better validation moving IoU since epoch {p.best['epoch']}"


def to_device(
    batch: dict[str, torch.Tensor], device: torch.device, memory_format: torch.memory_format
) -> dict[str, torch.Tensor]:
    """The batch on ``device``, its images in the network's memory format."""
    moved = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    for key in ("rgb", "motion"):
        if key in moved:
            moved[key] = moved[key].contiguous(memory_format=memory_format)
    return moved


def _text(iou: float | None) -> str:
    return "undefined" if iou is None else f"{iou:.3f}"


def autocast(device: torch.device, dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    return torch.autocast(device.type, dtype=dtype) if dtype is not None else contextlib.nullcontext()


@torch.no_grad()
def evaluate(p: Parts) -> tuple[IoUCounter, IoUCounter | None]:
    """Loss and IoU over the validation split, and flip-averaged (`bevmod_model.mirror`, as eval and predict run
    it) where the configuration measures that; each process scores its share, the counts are summed."""
    if p.processes.world > 1:  # the same BatchNorm statistics everywhere: rank 0's, as in its checkpoint
        for buffer in p.net.buffers():
            dist.broadcast(buffer, src=0)
    p.net.eval()
    device, head, motion = p.processes.device, p.config.model.head, p.config.model.motion
    counter = IoUCounter(2, device)
    flipped = IoUCounter(2, device) if p.config.measures_flip_average else None
    for batch in p.val_loader:
        batch = to_device(batch, device, p.memory_format)
        with autocast(device, p.amp_dtype):
            logits = p.net(batch["rgb"], batch.get("motion"), batch["P"])
        counter.update(logits, batch["target"], p.criterion(logits, batch["target"]))
        if flipped is not None:
            mirrored = to_device(mirrored_inputs(batch, motion), device, p.memory_format)
            with autocast(device, p.amp_dtype):
                mirror_logits = p.net(mirrored["rgb"], mirrored.get("motion"), mirrored["P"])
            prob = flip_averaged(torch.sigmoid(logits.float()), torch.sigmoid(mirror_logits.float()), batch["P"], head)
            flipped.update(torch.logit(prob, eps=1e-6), batch["target"])
    p.net.train()
    for one in (counter, flipped):
        if one is not None:
            sum_over_processes(one.tensors(), p.processes)
    return counter, flipped


def save_epoch(p: Parts, epochs_done: int, improved: bool) -> None:
    """last.pt, best.pt when this is the best epoch (``p.best``), then the resumable state.pt and the metrics."""
    metrics = p.history[-1]
    record = dataclasses.replace(
        p.record,
        epoch=epochs_done,
        metrics=metrics,
        best=p.best,
        threshold=metrics["val_threshold"],
        threshold_chosen_on=f"the validation {drives_in_words(p.record.val_drives, 'the checkpoint record')}: the "
        "highest moving IoU over thresholds 0.01 .. 0.99 at this epoch"
        + (", with flip averaging and without, the better kept" if metrics.get("val_other_threshold") else ""),
        flip_average=metrics.get("val_flip_average", False),
        threshold_other_flip=metrics.get("val_other_threshold"),
    )
    save_checkpoint(p.run_dir / "last.pt", p.net, p.config.model, record)
    if improved:
        save_checkpoint(p.run_dir / "best.pt", p.net, p.config.model, record)
    save_state(
        p.run_dir / "state.pt",
        {
            "epochs_done": epochs_done,
            "model": p.net.state_dict(),
            "optimizer": p.optimizer.state_dict(),
            "scheduler": p.scheduler.state_dict(),
            "scaler": p.scaler.state_dict(),
            "random": random_states(),
            "best": p.best,
            "history": p.history,
        },
    )
    write_metrics(p.run_dir, p.history)


def stop(p: Parts, reason: str) -> str:
    done = p.history[-1]["epoch"] if p.history else 0
    kept = f"the last good checkpoint is last.pt (epoch {done})" if done else "no checkpoint was written"
    p.log(f"stopped: {reason}; {kept}")
    return f"stopped: {reason}"
