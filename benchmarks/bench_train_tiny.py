"""The `tiny` preset end to end on synthetic drives: how long it trains and how far validation moving IoU rises.

    python benchmarks/bench_train_tiny.py                  # 32 synthetic drives of 12 frames at 414x125
    python benchmarks/bench_train_tiny.py --drives 16 --variant ipm --out /tmp/tiny

Synthetic drives (`bevmod synth`, seed 5), labelled and flowed with the
stages' defaults; the last four drives are the validation split. Prints the
machine, the time of each stage, the per-epoch figures, and the validation
moving IoU against that of an all-static prediction (no cell moving: 0 when
the split has moving vehicles). The best checkpoint is loaded back with
`bevmod_model.load_checkpoint` and scored again as a check.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_core.samples import usable_samples
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_model import load_checkpoint
from bevmod_synth import SynthConfig, generate
from bevmod_train import TrainConfig, preset, train
from bevmod_train.data import FrameDataset
from bevmod_train.metrics import IoUCounter


class Printed:
    """Progress as plain lines: the run's log, nothing per step."""

    def start(self, key: str, description: str, total: int | None) -> None:
        pass

    def advance(self, key: str, steps: int = 1) -> None:
        pass

    def log(self, message: str) -> None:
        print(f"  {message}", flush=True)


def machine() -> str:
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs ({usable} usable), "
        f"load average {os.getloadavg()[0]:.1f}, python {platform.python_version()}, torch {torch.__version__}, numpy {np.__version__}"
    )


def rescore(run: Path, labels_path: Path, flow_path: Path) -> tuple[float, float]:
    """Validation moving IoU of best.pt as the model package loads it, and of an all-static prediction."""
    checkpoint = load_checkpoint(run / "best.pt")
    config = TrainConfig.from_dict(checkpoint.record.train_config)
    net = checkpoint.model.eval()
    with LabelsReader(labels_path) as labels, FlowCacheReader(flow_path) as flow:
        val = [s for s in usable_samples(labels, flow) if s.drive in checkpoint.record.val_drives]
        dataset = FrameDataset(labels, flow, val, config, augment=False)
        model, nothing_moves = IoUCounter(2, torch.device("cpu")), IoUCounter(2, torch.device("cpu"))
        with torch.no_grad():
            for batch in DataLoader(dataset, batch_size=8):
                logits = net(batch["rgb"], batch.get("motion"), batch["P"])
                model.update(logits, batch["target"], torch.zeros(()))
                static = torch.stack([torch.full_like(logits[:, 0], -1.0), torch.ones_like(logits[:, 1])], dim=1)
                nothing_moves.update(static, batch["target"], torch.zeros(()))
    return model.iou()[0], nothing_moves.iou()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=32)
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--variant", default="flow")
    parser.add_argument("--out", type=Path, help="keep everything here (default: a temporary folder)")
    args = parser.parse_args()

    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.out or Path(tmp)
        labels, flow, run = folder / "labels.mcap", folder / "flow.h5", folder / "run"
        started = time.perf_counter()
        synth = SynthConfig(drives=args.drives, frames=args.frames, seed=5, image_size=(414, 125), write_velodyne=False)
        generate(folder / "kitti", synth)
        label_kitti(folder / "kitti", labels)
        flow_cache(labels, flow, FlowConfig(), workers=1)
        prepared = time.perf_counter()
        print(
            f"{args.drives} drives x {args.frames} frames synthesised, labelled and flowed in {prepared - started:.0f} s"
        )

        last_four = tuple(f"*_{n:04d}_sync" for n in range(args.drives - 3, args.drives + 1))
        config = preset("tiny", args.variant, val_drives=last_four)
        summary = train(labels, flow, run, config, Printed())
        trained = time.perf_counter()
        print(f"tiny preset, variant {args.variant}: {config.epochs} epochs in {trained - prepared:.0f} s")

        model_iou, static_iou = rescore(run, labels, flow)
        print(
            f"validation moving IoU: best {summary['best']['val_moving_iou']:.3f} (epoch {summary['best']['epoch']}), "
            f"last {summary['last']['val_moving_iou']:.3f}; best.pt reloaded: {model_iou:.3f}; "
            f"all-static prediction: {static_iou:.3f}"
        )


if __name__ == "__main__":
    main()
