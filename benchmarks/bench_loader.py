"""Does the data loader keep up with the model? Loader samples/s with 0, 1 and 2 workers beside the training step.

    python benchmarks/bench_loader.py                                   # synthetic drives at 1242x375, flow at 0.5
    python benchmarks/bench_loader.py --labels labels.mcap --flow flow.h5 --preset paper

The loader figure is the training set's loader as `bevmod train` builds it
(augmentation on: flip, jitter), batch of the preset, timed over whole
batches after the first (which includes starting the workers), with torch's
threads in this process set as `bevmod train` sets them (the CPUs less the
workers). The step figure is one optimiser step of the preset's model
(forward, weighted BCE, backward, Ranger) on a batch already in memory, the
median after two warm-up steps, with one thread and with all CPUs.
Wall times: other load on the machine blurs them.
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
from torch.utils.data import DataLoader, RandomSampler

from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_core.samples import usable_samples
from bevmod_model import OUTPUT_CHANNELS, build_model
from bevmod_train import preset
from bevmod_train.data import FrameDataset
from bevmod_train.distributed import cpu_threads
from bevmod_train.loss import ChannelWeights, WeightedBCE
from bevmod_train.optim import build_optimizer


def machine() -> str:
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs ({usable} usable), "
        f"load average {os.getloadavg()[0]:.1f}, python {platform.python_version()}, torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"numpy {np.__version__}"
    )


def synthetic_inputs(folder: Path) -> tuple[Path, Path]:
    """Three synthetic drives of 16 frames at KITTI's 1242x375, labelled, with flow at half scale (621x188)."""
    from bevmod_flow import FlowConfig, flow_cache
    from bevmod_label import label_kitti
    from bevmod_synth import SynthConfig, generate

    generate(folder / "kitti", SynthConfig(drives=3, frames=16, write_velodyne=False))
    labels, flow = folder / "labels.mcap", folder / "flow.h5"
    label_kitti(folder / "kitti", labels)
    flow_cache(labels, flow, FlowConfig(scale=0.5), workers=1)
    return labels, flow


def loader_rate(dataset: FrameDataset, batch: int, workers: int, batches: int) -> float:
    """Samples per second over ``batches`` batches, after a first one that starts the workers and opens the readers."""
    draws = RandomSampler(dataset, replacement=True, num_samples=batch * (batches + 1))
    iterator = iter(DataLoader(dataset, batch_size=batch, sampler=draws, num_workers=workers))
    next(iterator)
    started = time.perf_counter()
    seen = sum(batch["rgb"].shape[0] for batch in iterator)
    return seen / (time.perf_counter() - started)


def step_time(dataset: FrameDataset, batch: int, steps: int) -> float:
    config = dataset.config
    model = build_model(config.model)
    optimizer = build_optimizer(list(model.parameters()), config)
    criterion = WeightedBCE(ChannelWeights.from_frequencies(OUTPUT_CHANNELS, (0.01, 0.02)))
    items = [dataset[(0, i % len(dataset))] for i in range(batch)]
    inputs = {k: torch.stack([item[k] for item in items]) for k in items[0]}
    times = []
    for _ in range(steps + 2):
        started = time.perf_counter()
        loss = criterion(model(inputs["rgb"], inputs.get("motion"), inputs["P"]), inputs["target"])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - started)
    return float(np.median(times[2:]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=Path)
    parser.add_argument("--flow", type=Path)
    parser.add_argument("--preset", default="tiny", choices=["tiny", "paper"])
    parser.add_argument("--batches", type=int, default=12, help="batches timed per worker count")
    parser.add_argument("--steps", type=int, default=3, help="training steps timed")
    args = parser.parse_args()

    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        labels_path, flow_path = (args.labels, args.flow) if args.labels else synthetic_inputs(Path(tmp))
        config = preset(args.preset)
        with LabelsReader(labels_path) as labels, FlowCacheReader(flow_path) as flow:
            dataset = FrameDataset(labels, flow, usable_samples(labels, flow), config, augment=True)
            image = labels.camera(dataset.samples[0].drive)
        width, height = config.model.input_size
        print(
            f"preset {args.preset}: {len(dataset)} samples of {image.width}x{image.height} images, flow fields "
            f"{'x'.join(map(str, dataset.field_sizes[dataset.samples[0].drive]))}, input {width}x{height}, "
            f"grid {config.model.grid.rows}x{config.model.grid.cols}, batch {config.batch_size}"
        )
        for workers in (0, 1, 2):
            torch.set_num_threads(cpu_threads(0, workers, 1))  # as `bevmod train` sets them
            rate = loader_rate(dataset, config.batch_size, workers, args.batches)
            print(f"loader, {workers} workers ({torch.get_num_threads()} threads here): {rate:7.1f} samples/s")
        for threads in sorted({1, cpu_threads(0, 0, 1)}):
            torch.set_num_threads(threads)
            seconds = step_time(dataset, config.batch_size, args.steps)
            print(
                f"training step ({args.preset} model, batch {config.batch_size}, {threads} threads): {seconds:.3f} s "
                f"= {config.batch_size / seconds:.1f} samples/s"
            )
        print(f"load average at the end: {os.getloadavg()[0]:.1f} (other processes share these CPUs)")


if __name__ == "__main__":
    main()
