"""Every speed ratio of issue 13 in one run, side by side, with the machine and the load average beside each figure.

    python benchmarks/bench_speed.py            # the paper's network at 832x256, batch 1 and 16; the tiny training
                                                # step; the flow stage against the bare DIS call (about 30 min, 2 cores)
    python benchmarks/bench_speed.py --quick    # a smoke run of every path on a narrow network (a few minutes)
    python benchmarks/bench_speed.py --no-compile --no-flow

1. The paper's network (RGB + flow, learned view transform, 832x256, random
   weights) through `bevmod_model.Predictor.network`, the call `bevmod eval`
   times (inputs to probabilities): torch fp32 eager (channels-last maps on a
   CPU, as `bevmod eval` runs it) and the same in NCHW; bf16 autocast alone;
   bf16 autocast + channels_last (`--precision bf16`); torch.compile of both
   where it works on this CPU; the network exported to ONNX (`bevmod export`)
   in ONNX Runtime fp32 and OpenVINO fp32, bf16 and int8 (`--runtime`; int8
   calibrated on random inputs here: its IoU cost is `bevmod eval`'s). Each
   figure is the median of ``--rounds`` rounds taken in turns (others' load
   on a shared machine then blurs all alike), each the best of a few passes
   after a warm-up; the ratio is against fp32 eager of the same round set, and
   the largest probability difference from fp32 eager is beside it.
2. The tiny preset's training step (batch 4: forward, loss, backward, Ranger
   step, as `bevmod_train.loop.fit` does it) in fp32 with NCHW maps, in fp32
   with channels_last (what training takes on a CPU since bf16 is not native
   everywhere) and in bf16 + channels_last, for the variants flow, ipm and
   depth, in turns.
3. `bevmod flow` with one worker against the bare OpenCV DIS call on the same
   frames (`bench_flow.bare` and `bench_flow.stage`, in turns).

Prints a Markdown table at the end. Runtimes that are not installed are
reported as such, not skipped silently.
"""

from __future__ import annotations

import argparse
import copy
import functools
import importlib.util
import os
import statistics
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

# bench_model.py and bench_flow.py sit beside this script, so `python benchmarks/bench_speed.py` finds them.
from bench_model import KITTI_P, KITTI_SIZE, machine

from bevmod_core.errors import BevmodError
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti.calib import scale_projection
from bevmod_model import OUTPUT_CHANNELS, BEVModNet, Checkpoint, ModelConfig, Predictor, TrainingRecord, build_model
from bevmod_model.export import example_inputs, export_onnx
from bevmod_model.runtime import cpu_has_bf16

CPU = torch.device("cpu")
ROWS: list[tuple[str, ...]] = []  # the Markdown table, filled as the sections run


def load() -> str:
    return "load {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def row(*cells: str) -> None:
    ROWS.append((*cells, load()))
    print(" | ".join(ROWS[-1]), flush=True)


def best_seconds(run: Callable[[], object], passes: int, device: torch.device) -> float:
    """Best of ``passes`` after one warm-up pass (others' work on a shared CPU only ever adds), synchronised."""

    def synchronised() -> None:
        run()
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    synchronised()
    times = []
    for _ in range(passes):
        start = time.perf_counter()
        synchronised()
        times.append(time.perf_counter() - start)
    return min(times)


# ---------------------------------------------------------------------------- 1. the network, by precision and runtime


def network_paths(
    base: BEVModNet, onnx_path: Path, compile_: bool, device: torch.device
) -> tuple[dict[str, Callable[[dict], torch.Tensor]], dict[str, str]]:
    """name -> a call from a batch to probabilities, all with ``base``'s weights (``onnx_path`` is its export);
    and name -> why, for the paths that cannot run here."""
    config = base.config
    paths: dict[str, Callable[[dict], torch.Tensor]] = {}
    problems: dict[str, str] = {}

    def predictor(**options: Any) -> Predictor:
        checkpoint = Checkpoint(copy.deepcopy(base), config, TrainingRecord(), "bench")  # each its own memory format
        return Predictor(checkpoint, device, **options)

    paths["torch fp32 eager"] = predictor(precision="fp32").network  # channels-last on a CPU, as eval runs it
    nchw = copy.deepcopy(base).to(device)

    def nchw_path(dtype: torch.dtype | None) -> Callable[[dict], torch.Tensor]:
        def run(batch: dict) -> torch.Tensor:
            with torch.inference_mode(), torch.autocast(device.type, dtype=dtype or torch.float32, enabled=bool(dtype)):
                inputs = [None if batch.get(k) is None else batch[k].to(device) for k in ("rgb", "motion", "P")]
                return torch.sigmoid(nchw(*inputs).float())

        return run

    paths["torch fp32, NCHW"] = nchw_path(None)
    paths["torch bf16 autocast, NCHW"] = nchw_path(torch.bfloat16)
    paths["torch bf16 + channels_last (--precision bf16)"] = predictor(precision="bf16").network
    for precision in ("fp32", "bf16"):
        name = f"torch.compile {precision}" + (" + channels_last" if precision == "bf16" else "")
        if not compile_:
            problems[name] = "not run (--no-compile)"
            continue
        compiled = predictor(precision=precision)
        compiled.net = torch.compile(compiled.net)  # compiled at its first call, the warm-up pass
        paths[name] = compiled.network
    # int8's speed only: calibrated on random inputs (its IoU cost is `bevmod eval --precision int8`'s).
    calibration = [dict(zip(("rgb", "motion", "P"), example_inputs(config, 2), strict=True))] * 4
    runtimes = (("onnxruntime", "fp32"), ("openvino", "fp32"), ("openvino", "bf16"), ("openvino", "int8"))
    for runtime, precision in runtimes:
        name = f"{runtime} {precision} (--runtime {runtime}" + (" --precision int8)" if precision == "int8" else ")")
        missing = [
            m for m in (runtime, "nncf" if precision == "int8" else runtime) if importlib.util.find_spec(m) is None
        ]
        if missing:
            problems[name] = f"{missing[0]} is not installed"
            continue
        try:
            paths[name] = predictor(
                precision=precision, runtime=runtime, exported=onnx_path, calibration=calibration
            ).network
        except BevmodError as exc:  # e.g. OpenVINO on a CUDA device, ONNX Runtime without its CUDA provider
            problems[name] = exc.one_line()
    return paths, problems


def network_section(
    config: ModelConfig,
    batches: tuple[int, ...],
    rounds: int,
    passes: int,
    compile_: bool,
    device: torch.device = CPU,
) -> None:
    """Every path of `network_paths` at each batch size, in turns, against torch fp32 eager."""
    width, height = config.input_size
    with tempfile.TemporaryDirectory() as folder:
        onnx_path = Path(folder) / "model.onnx"
        torch.manual_seed(0)
        base = build_model(config).eval()
        started, cpu = time.perf_counter(), time.process_time()
        export_onnx(Checkpoint(base, config, TrainingRecord(), "bench"), onnx_path)
        print(f"export to ONNX: {time.perf_counter() - started:.0f} s, {time.process_time() - cpu:.0f} CPU s, "
              f"{onnx_path.stat().st_size / 2**20:.0f} MiB, {load()}")  # fmt: skip
        paths, failed = network_paths(base, onnx_path, compile_, device)  # the runtimes have read the file: it can go
    gen = torch.Generator().manual_seed(0)
    P = torch.from_numpy(scale_projection(KITTI_P, KITTI_SIZE, config.input_size)).float()
    inputs = {
        b: {
            "rgb": torch.randn(b, 3, height, width, generator=gen),
            "motion": torch.randn(b, 2, height, width, generator=gen),
            "P": P.expand(b, 3, 4).contiguous(),
        }
        for b in batches
    }
    seconds: dict[tuple[str, int], list[float]] = {}
    for round_ in range(rounds):
        for name, run in paths.items():
            for b in batches:
                if name in failed:
                    continue
                try:
                    once = functools.partial(run, inputs[b])
                    seconds.setdefault((name, b), []).append(best_seconds(once, passes if b == 1 else 1, device))
                except Exception as exc:  # torch.compile without a compiler, say: report it and go on
                    failed[name] = f"failed: {type(exc).__name__}: {str(exc).strip().splitlines()[0][:160]}"
                    traceback.print_exc(limit=2)
        print(f"network round {round_ + 1}/{rounds} done, {load()}", flush=True)
    for name, why in failed.items():
        row(f"network {width}x{height}", name, "", "", "", "", why)
    baseline = "torch fp32 eager"
    for b in batches:
        expected = paths[baseline](inputs[b])
        for name, run in paths.items():
            if name in failed:
                continue
            ms = 1000 * statistics.median(seconds[(name, b)])
            ratio = statistics.median(seconds[(baseline, b)]) / statistics.median(seconds[(name, b)])
            difference = float((run(inputs[b]) - expected).abs().max())
            row(f"network {width}x{height}", name, str(b), f"{ms:.1f} ms", f"{1000 * b / ms:.1f} fps",
                f"{ratio:.2f}x", f"max abs dp {difference:.1e}")  # fmt: skip


# ---------------------------------------------------------------------------- 2. the tiny training step


def tiny_training_step(
    variant: str, amp: torch.dtype | None, layout: torch.memory_format = torch.channels_last
) -> tuple[Callable[[], None], int]:
    """One optimiser step of the tiny preset's ``variant`` on a fixed random batch, as `bevmod_train.loop.fit`
    does it (forward, loss, backward, Ranger step), in fp32 or under ``amp`` autocast, maps in ``layout`` (what
    training takes on a CPU: channels_last); and the batch size. Also what benchmarks/bench_side_by_side.py times."""
    from bevmod_model.views import DepthNet
    from bevmod_train import preset
    from bevmod_train.loop import autocast, to_device
    from bevmod_train.loss import ChannelWeights, DepthLoss, WeightedBCE
    from bevmod_train.optim import build_optimizer

    config = preset("tiny", variant)
    width, height = config.model.input_size
    rows, cols = config.model.grid.shape
    gen = torch.Generator().manual_seed(0)
    depth = torch.rand(config.batch_size, height, width, generator=gen) * 40
    batch = {
        "rgb": torch.randn(config.batch_size, 3, height, width, generator=gen),
        "motion": torch.randn(config.batch_size, config.model.motion_channels, height, width, generator=gen),
        "P": torch.from_numpy(scale_projection(KITTI_P, KITTI_SIZE, (width, height))).float().expand(
            config.batch_size, 3, 4).contiguous(),
        "target": (torch.rand(config.batch_size, 2, rows, cols, generator=gen) < 0.05).float(),
        "depth": torch.where(torch.rand(depth.shape, generator=gen) < 0.05, depth, torch.zeros_like(depth)),
    }  # fmt: skip
    if config.model.head == "front":  # an image-plane target at the input size
        batch["target"] = (torch.rand(config.batch_size, 2, height, width, generator=gen) < 0.05).float()
    torch.manual_seed(0)
    net = build_model(config.model).train()
    net.to(memory_format=layout)
    optimizer = build_optimizer(list(net.parameters()), config)
    criterion = WeightedBCE(ChannelWeights.from_frequencies(OUTPUT_CHANNELS, (0.02, 0.05)))
    depth_loss = DepthLoss(net.view_transform.depths, DepthNet.STRIDE) if config.depth_weight else None

    def step() -> None:
        moved = to_device(batch, CPU, layout)
        with autocast(CPU, amp):
            logits, depth_logits = net(moved["rgb"], moved["motion"], moved["P"], with_depth=True)
            loss = criterion(logits, moved["target"])
            if depth_loss is not None:
                loss = loss + config.depth_weight * depth_loss(depth_logits, moved["depth"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return step, config.batch_size


def train_section(variants: tuple[str, ...], rounds: int, steps: int) -> None:
    for variant in variants:
        settings = (("fp32, NCHW", None, torch.contiguous_format), ("fp32 + channels_last", None, torch.channels_last),
                    ("bf16 + channels_last", torch.bfloat16, torch.channels_last))  # fmt: skip
        runs = {name: tiny_training_step(variant, amp, layout) for name, amp, layout in settings}
        batch_size = runs["fp32, NCHW"][1]
        seconds: dict[str, list[float]] = {}
        for _ in range(rounds):
            for precision, (step, _) in runs.items():
                step()  # warm-up
                started = time.perf_counter()
                for _ in range(steps):
                    step()
                seconds.setdefault(precision, []).append((time.perf_counter() - started) / steps)
        base = statistics.median(seconds["fp32, NCHW"])
        for precision, times in seconds.items():
            rate = batch_size / statistics.median(times)
            row(f"tiny training step, {variant}", precision, str(batch_size),
                f"{1000 * statistics.median(times):.0f} ms", f"{rate:.1f} samples/s",
                f"{base / statistics.median(times):.2f}x", "")  # fmt: skip


# ---------------------------------------------------------------------------- 3. flow: the stage against bare DIS


def flow_section(drives: int, frames: int, rounds: int) -> None:
    import cv2
    from bench_flow import _pairs, bare, stage, synthetic_labels

    from bevmod_flow import FlowConfig

    cv2.setNumThreads(1)  # as bench_flow: one OpenCV thread per process, bare and stage alike
    config = FlowConfig()
    with tempfile.TemporaryDirectory() as folder:
        labels = synthetic_labels(Path(folder), drives, frames)
        pairs = len(_pairs(labels))
        bare_s, steady_s = [], []
        for _ in range(rounds):
            bare_s.append(bare(labels, config, 1)[0])
            _, timeline, _ = stage(labels, Path(folder) / "flow.h5", config, 1)
            seconds, counted = timeline.steady(1)
            steady_s.append(seconds / counted * pairs)
    b, s = statistics.median(bare_s), statistics.median(steady_s)
    row(
        "flow, 1 process, 1242x375",
        "bare DIS call",
        "",
        f"{1000 * b / pairs:.0f} ms",
        f"{pairs / b:.1f} fps",
        "1.00x",
        "",
    )
    row("flow, 1 process, 1242x375", "bevmod flow (steady)", "", f"{1000 * s / pairs:.0f} ms", f"{pairs / s:.1f} fps",
        f"{b / s:.2f}x", f"stage / bare {s / b:.2f}x")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke run: a narrow network, one round, few steps")
    parser.add_argument("--rounds", type=int, default=3, help="rounds taken in turns; medians are compared")
    parser.add_argument("--no-compile", action="store_true", help="skip torch.compile (minutes of compiling)")
    parser.add_argument("--no-train", action="store_true")
    parser.add_argument("--no-flow", action="store_true")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print(f"bf16 native on this CPU (AMX or AVX512-BF16): {cpu_has_bf16()}; torch threads {torch.get_num_threads()}")
    started = time.perf_counter()
    if args.quick:
        config = ModelConfig(input_size=(320, 96), grid=BEVGrid(cell=0.5), encoder_width=16,
                             decoder_widths=(64, 32, 16, 16, 8))  # fmt: skip
        network_section(config, (1, 2), rounds=1, passes=1, compile_=not args.no_compile)
    else:
        network_section(ModelConfig(), (1, 16), args.rounds, passes=3, compile_=not args.no_compile)
    if not args.no_train:
        train_section(("flow", "ipm", "depth"), rounds=1 if args.quick else args.rounds, steps=2 if args.quick else 8)
    if not args.no_flow:
        flow_section(*((2, 6) if args.quick else (3, 41)), rounds=1 if args.quick else args.rounds)
    print(f"\ntotal {time.perf_counter() - started:.0f} s; machine: {machine()}\n")
    print("| what | how | batch | time | rate | vs the first row of its group | note | load average |")
    print("|---|---|---|---|---|---|---|---|")
    for cells in ROWS:
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
