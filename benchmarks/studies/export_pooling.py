"""Before and after, in one run: the learned view transform's pooling in the exported graph.

    python -m benchmarks.studies.export_pooling      # the paper's network at 832x256, batch 1 (under a minute)

The paper's network (random weights) is exported twice: once with
``adaptive_avg_pool2d`` as PyTorch's exporter decomposes it (gathers and
selects, the graph before `bevmod_model.export.ExportableResampleToBEV`), once
as bevmod exports it now (two products with constant matrices). Each file runs
in ONNX Runtime fp32 and OpenVINO fp32 and bf16, in turns over ``--rounds``
rounds, best of a few passes each; medians, the ratio old / new, the node
count of each graph and the load average are printed.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import tempfile
from pathlib import Path

import torch

from benchmarks.bench_speed import best_seconds, load

# bench_model.py and bench_speed.py sit beside this script.
from benchmarks.common import machine
from bevmod_model import Checkpoint, ModelConfig, TrainingRecord, build_model
from bevmod_model import export as export_module
from bevmod_model.export import example_inputs, export_onnx
from bevmod_model.runtimes import OnnxRuntimeNetwork, OpenVinoNetwork

CPU = torch.device("cpu")


def export_both(checkpoint: Checkpoint, folder: Path) -> dict[str, Path]:
    paths = {"exporter's pooling (before)": folder / "before.onnx", "matrix products (now)": folder / "now.onnx"}
    swap = export_module.ResampleToBEV
    export_module.ResampleToBEV = type("NotSwapped", (), {})  # `exportable` then leaves the view transform as it is
    try:
        export_onnx(checkpoint, paths["exporter's pooling (before)"])
    finally:
        export_module.ResampleToBEV = swap
    export_onnx(checkpoint, paths["matrix products (now)"])
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    print(f"machine: {machine()}")
    config = ModelConfig()
    torch.manual_seed(0)
    checkpoint = Checkpoint(build_model(config).eval(), config, TrainingRecord(), "bench")
    rgb, motion, P = example_inputs(config, batch=1)
    runtimes = [("onnxruntime", "fp32"), ("openvino", "fp32"), ("openvino", "bf16")]
    runtimes = [(r, p) for r, p in runtimes if importlib.util.find_spec(r) is not None]
    with tempfile.TemporaryDirectory() as folder:
        paths = export_both(checkpoint, Path(folder))
        onnx = importlib.import_module("onnx")
        nodes = {name: len(onnx.load(str(path)).graph.node) for name, path in paths.items()}
        networks = {
            (name, runtime, precision): (
                OnnxRuntimeNetwork(path, precision, CPU) if runtime == "onnxruntime"
                else OpenVinoNetwork(path, precision, CPU)
            )
            for name, path in paths.items()
            for runtime, precision in runtimes
        }  # fmt: skip
    seconds: dict[tuple[str, str, str], list[float]] = {key: [] for key in networks}
    for round_ in range(args.rounds):
        for key, network in networks.items():
            seconds[key].append(best_seconds(lambda network=network: network(rgb, motion, P), 3, CPU))
        print(f"round {round_ + 1}/{args.rounds} done, {load()}", flush=True)
    print("\n| runtime | graph | ONNX nodes | time, batch 1 | before / now | load average |\n|---|---|---|---|---|---|")
    before, now = paths
    for runtime, precision in runtimes:
        old = statistics.median(seconds[(before, runtime, precision)])
        for name in paths:
            ms = 1000 * statistics.median(seconds[(name, runtime, precision)])
            ratio = f"{old / (ms / 1000):.2f}x" if name == now else ""
            print(f"| {runtime} {precision} | {name} | {nodes[name]} | {ms:.1f} ms | {ratio} | {load()} |")
    print(f"\nmachine: {machine()}")


if __name__ == "__main__":
    main()
