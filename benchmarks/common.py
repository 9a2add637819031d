"""What the benchmarks share: the machine they ran on, the studies' command line and records, scored frames.

`ScoredFrames` runs the frames of some drives through a checkpoint's
`Predictor` with their ground truth, as `bevmod eval` makes them (its
`EvalFrames` inputs, its `GroundTruth` of the vehicles on the checkpoint's
grid), for the error analyses that read a checkpoint's decisions frame by
frame in ways the report does not.
"""

from __future__ import annotations

import argparse
import contextlib
import fnmatch
import json
import os
import platform
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from bevmod_synth.config import DATE

VECTOR_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")  # what decides the fastest path on a CPU


def machine() -> str:
    """The machine a figure was measured on: platform, CPU model and the flags that decide its fastest path, cores,
    load, and the versions of the libraries that shape the figures (those installed)."""
    cpu, flags = platform.processor() or platform.machine(), "flags unknown"
    with contextlib.suppress(OSError):
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), cpu)
        found = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
        flags = " ".join(f for f in VECTOR_FLAGS if f in found) or "no AVX2"
    libraries = []
    for name in ("torch", "numpy", "opencv-python-headless", "h5py", "openvino", "onnxruntime"):
        with contextlib.suppress(PackageNotFoundError):
            libraries.append(f"{name} {version(name)}")
    return (
        f"{platform.platform()} | {cpu} ({flags}) | {os.cpu_count()} CPUs | {load_average()} | "
        f"python {platform.python_version()}, {', '.join(libraries)}"
    )


def load_average() -> str:
    """Others' work on a shared machine slows every figure: say how busy it was."""
    loads = os.getloadavg() if hasattr(os, "getloadavg") else ()
    return "load average " + (" ".join(f"{x:.1f}" for x in loads) or "n/a")


def drive_names(first: int, count: int) -> list[str]:
    """The names `bevmod synth --first-drive FIRST --drives COUNT` writes."""
    return [f"{DATE}_drive_{n:04d}_sync" for n in range(first, first + count)]


def study_commands(
    doc: str | None,
) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser, argparse._SubParsersAction]:
    """A training study's command line: `data DIR [--workers N]` and `run DIR NAME [--set FIELD=VALUE]...`.

    ``--set`` takes what `bevmod train --set` takes (``epochs=8``, ``model.lift_pooling=mean``). Returns the parser,
    its `run` parser and its subcommands, for the study's own options and commands.
    """
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    subparsers = parser.add_subparsers(dest="command", required=True)
    data = subparsers.add_parser("data")
    data.add_argument("folder", type=Path)
    data.add_argument("--workers", type=int, default=2)
    one = subparsers.add_parser("run")
    one.add_argument("folder", type=Path)
    one.add_argument("name")
    one.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a training configuration field")
    return parser, one, subparsers


def record(folder: Path, row: dict[str, Any]) -> None:
    """One run's line: appended to FOLDER/results.jsonl, where the write-up's tables come from, and printed."""
    with open(folder / "results.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row))


def argument_parser(description: str | None) -> argparse.ArgumentParser:
    """The options every analysis takes (a checkpoint, its labels and flow, the drives); a script adds its own."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--labels", type=Path, required=True)
    parser.add_argument("--flow", type=Path, required=True)
    parser.add_argument("--drives", action="append", required=True, help="drive names or globs")
    return parser


@dataclass(frozen=True)
class ScoredFrame:
    probability: np.ndarray  # float32 (2, rows, cols): moving, static
    moving: np.ndarray  # bool (rows, cols), the vehicles' ground truth
    static: np.ndarray
    classes: np.ndarray  # uint8 class layer (`class_layer_value`)


class ScoredFrames:
    """``for frame in ScoredFrames(args)``: every frame of the drives, batched through the network (precision auto)."""

    def __init__(self, args: argparse.Namespace):
        # Imported here, so that the stages' benchmarks need only their own stage's packages to import this module.
        from bevmod_core.flowcache import FlowCacheReader
        from bevmod_core.labels import LabelsReader
        from bevmod_core.samples import usable_samples
        from bevmod_model import load_checkpoint

        self.checkpoint = load_checkpoint(args.checkpoint)
        self.threshold = self.checkpoint.record.threshold
        self.labels, self.flow = LabelsReader(args.labels), FlowCacheReader(args.flow)
        self.samples = [
            s for s in usable_samples(self.labels, self.flow) if any(fnmatch.fnmatch(s.drive, g) for g in args.drives)
        ]
        self.grid = self.checkpoint.config.grid

    def __iter__(self) -> Iterator[ScoredFrame]:
        import torch

        from bevmod_core.kitti import VEHICLE_CLASSES
        from bevmod_core.labels import class_layer_value
        from bevmod_eval.scoring import EvalFrames
        from bevmod_eval.selection import GroundTruth
        from bevmod_model import Predictor

        predictor = Predictor(self.checkpoint, "cpu", "auto")
        truth = GroundTruth(self.labels, self.grid, {name: class_layer_value(name) for name in VEHICLE_CLASSES})
        frames = EvalFrames(self.labels, self.flow, self.samples, self.checkpoint.config)
        for start in range(0, len(self.samples), 8):
            items = [frames[i] for i in range(start, min(start + 8, len(self.samples)))]
            probability = predictor.batch({key: torch.stack([x[key] for x in items]) for key in items[0]})[0]
            for k, sample in enumerate(self.samples[start : start + len(items)]):
                moving, static, classes = truth(sample.drive, sample.frame)
                yield ScoredFrame(probability[k].float().numpy(), moving, static, classes)
