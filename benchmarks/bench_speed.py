"""Every speed ratio in one run, side by side, with the machine and the load average beside each figure.

    python -m benchmarks.bench_speed --json docs/results/speed.json
                                                # the defaults of every variant, the training step, the flow stage
    python -m benchmarks.bench_speed --quick    # a smoke run: the tiny networks, batch 1 and 2, one round
    python -m benchmarks.bench_speed --rounds 2 --no-train --sizes tiny paper

0. The default path of `bevmod eval` at each batch (``--runtime auto --precision
   auto``, `bevmod_model.runtimes.choose_runtime`; in fp32 on a CPU timed by
   `fastest_fp32` in a fresh cache, as a first run here would) beside torch fp32 eager and every
   other path the project runs, for every variant (`depth`, `lift`, `flow`,
   `rgb_prev`, `front`) at the ``tiny`` preset's and the paper's sizes, batch 1
   and 16, through `bevmod_model.Predictor.network` (inputs to probabilities),
   random weights: torch fp32 (channels-last maps on a CPU, `--runtime torch`),
   torch bf16 + channels-last (`--precision bf16`; on a CPU that emulates
   bf16, where it is several times slower, at the tiny size and batch 1
   only), ONNX Runtime fp32,
   OpenVINO fp32, bf16 and int8 (int8 calibrated on random inputs, at the
   tiny size only: NNCF takes minutes per paper-size network; int8 moves
   decisions, so it is never a default). `depth` is `lift`'s network at
   inference (its depth loss is training's), so it is timed once and listed
   as both. Each figure is the best of ``--rounds`` rounds taken in turns,
   each the best of ``--passes`` passes (of one where a pass takes over half a second), after a
   warm-up (others' work on a shared machine only ever adds, and comes and
   goes within a round); the largest probability difference from fp32 eager
   is beside it. For each network and batch the JSON says whether the
   default is within 10 % of the fastest path that keeps the decisions (fp32
   in any runtime, and bf16 in torch where the CPU has it natively).
1. The paper's network in paths bevmod does not run (``--network``): NCHW
   maps, bf16 autocast alone, torch.compile.
2. The tiny preset's training step (batch 4: forward, loss, backward, Ranger
   step, as `bevmod_train.loop.fit` does it) in fp32 with NCHW maps, in fp32
   with channels_last (what training takes on a CPU since bf16 is not native
   everywhere) and in bf16 + channels_last, for the variants flow, ipm and
   depth, in turns.
3. `bevmod flow` with one worker against the bare OpenCV DIS call on the same
   frames (`bench_flow.bare` and `bench_flow.stage`, in turns), and the CPU
   time of each step the stage does for a frame beside the DIS call
   (`bench_flow.steps`): what is left between the two.

Prints a Markdown table at the end and, with ``--json``, writes every figure
with the machine, the versions and whether the background study
(``/work/repro-venv``) was running (docs/renderers/speed.py renders it).
Runtimes that are not installed are reported as such, not skipped silently.
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import functools
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import torch

from benchmarks.bench_model import KITTI_P, KITTI_SIZE
from benchmarks.common import machine
from bevmod_core.errors import BevmodError
from bevmod_core.kitti.calib import scale_projection
from bevmod_core.provenance import code_version
from bevmod_model import OUTPUT_CHANNELS, BEVModNet, Checkpoint, ModelConfig, Predictor, TrainingRecord, build_model
from bevmod_model.export import example_inputs, export_onnx
from bevmod_model.runtime import cpu_has_bf16
from bevmod_model.runtimes import GEOMETRIC_VIEWS, RuntimeChoice, choose_runtime

CPU = torch.device("cpu")
ROWS: list[tuple[str, ...]] = []  # the Markdown table, filled as the sections run
RESULT: dict[str, Any] = {}  # the JSON result file, filled as the sections run


def load() -> str:
    return "load {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def row(*cells: str) -> None:
    ROWS.append((*cells, load()))
    print(" | ".join(ROWS[-1]), flush=True)


LONG_PASS_S = 0.5


def best_seconds(run: Callable[[], object], passes: int, device: torch.device) -> float:
    """Best of ``passes`` after one warm-up pass (others' work on a shared CPU only ever adds), synchronised; of one
    where a pass takes over `LONG_PASS_S` (the runtime's threads waking are then a small part of it)."""

    def synchronised() -> float:
        start = time.perf_counter()
        run()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - start

    warm_up = synchronised()
    if warm_up > LONG_PASS_S:
        passes = 1
    return min(synchronised() for _ in range(passes))


# ---------------------------------------------------------------------------- 0. the default path of every variant

DEFAULT_VARIANTS = ("depth", "lift", "flow", "rgb_prev", "front")
SAME_NETWORK = {"depth": "lift"}  # at inference: depth's loss is training's, the network is lift's
# Every (runtime, precision) a user can ask `bevmod eval` for, beside the default.
OFFERED = (("torch", "fp32"), ("torch", "bf16"), ("onnxruntime", "fp32"), ("openvino", "fp32"), ("openvino", "bf16"),
           ("openvino", "int8"))  # fmt: skip


def keeps_decisions(runtime: str, precision: str) -> bool:
    """Whether a path decides as torch fp32 does (float rounding aside): fp32 anywhere, and torch's bf16, whose
    autocast keeps the geometry in float32 (its IoU cost is in every report); not int8, nor OpenVINO's bf16, which
    computes the geometry in bf16."""
    return precision == "fp32" or (runtime, precision) == ("torch", "bf16")


def default_paths(
    checkpoint: Checkpoint, onnx_path: Path, size: str, batches: tuple[int, ...]
) -> tuple[list[dict[str, Any]], dict[str, str], dict[int, RuntimeChoice]]:
    """Every offered path: dicts of name, runtime, precision, run (a batch to probabilities), the batches it runs
    at, those it is the default at and whether it keeps the decisions; name -> why for those that cannot run
    here; and the default's choice at each batch."""
    config = checkpoint.config

    def predictor(runtime: str, precision: str, batch: int = 1) -> Predictor:
        calibration = [dict(zip(("rgb", "motion", "P"), example_inputs(config, 2), strict=True))] * 4
        copied = Checkpoint(copy.deepcopy(checkpoint.model), config, checkpoint.record, "bench")
        return Predictor(copied, CPU, precision, runtime=runtime, exported=onnx_path, flip_average=False,
                         calibration=calibration if precision == "int8" else None, batch_size=batch)  # fmt: skip

    # What `bevmod eval` would run at each batch: in fp32 on a CPU it times the runtimes itself (a fresh cache).
    defaults = {b: predictor("auto", "auto", b).runtime_choice for b in batches}
    paths: list[dict[str, Any]] = []
    problems: dict[str, str] = {}
    for runtime, precision in OFFERED:
        name = f"{runtime} {precision}"
        if precision == "int8" and size != "tiny":
            problems[name] = "not run at this size (NNCF's quantization takes minutes per network)"
            continue
        if (runtime, precision) == ("torch", "bf16") and not cpu_has_bf16() and size != "tiny":
            problems[name] = "not run at this size: bf16 is emulated on this CPU, several times slower than fp32"
            continue
        missing = [
            m for m in (runtime, "nncf" if precision == "int8" else "onnx") if importlib.util.find_spec(m) is None
        ]
        if runtime != "torch" and missing:
            problems[name] = f"{missing[0]} is not installed"
            continue
        try:
            made = predictor(runtime, precision)
        except BevmodError as exc:  # OpenVINO's bf16 of a view transform that computes cells from P, say
            problems[name] = exc.one_line()
            continue
        default_at = [b for b, choice in defaults.items() if (choice.runtime, choice.precision) == (runtime, precision)]
        path = {"name": name, "runtime": runtime, "precision": precision, "default_at": default_at,
                "run": made.network, "batches": batches, "keeps_decisions": keeps_decisions(runtime, precision)}  # fmt: skip
        if runtime == "torch" and precision == "bf16" and not cpu_has_bf16():
            path["batches"] = batches[:1]
            path["note"] = "bf16 emulated on this CPU: batch 1 only"
        if runtime == "openvino" and precision == "bf16":
            hint = str(made.net.compiled.get_property("INFERENCE_PRECISION_HINT"))  # type: ignore[attr-defined]
            if "bf16" not in hint:  # OpenVINO takes the hint only where the CPU computes bf16
                problems[name] = "OpenVINO compiles it in f32 on this CPU (no bf16): OpenVINO fp32, not timed apart"
                continue
        paths.append(path)
    return paths, problems, defaults


def time_paths(
    paths: list[dict[str, Any]], inputs: dict[int, dict[str, torch.Tensor]], rounds: int, passes: int
) -> dict[tuple[str, int], float]:
    """Seconds per batch of each path at each of its batches: the best over ``rounds`` taken in turns, each the best
    of ``passes`` (`best_seconds`; others' work on a shared CPU only ever adds, and comes and goes
    faster than a round); failures noted."""
    seconds: dict[tuple[str, int], list[float]] = {}
    for _ in range(rounds):
        for b in inputs:  # each batch size's paths one after the other, so that they see the same load
            for path in paths:
                if "failed" in path or b not in path["batches"]:
                    continue
                try:
                    once = functools.partial(path["run"], inputs[b])
                    seconds.setdefault((path["name"], b), []).append(best_seconds(once, passes, CPU))
                except Exception as exc:  # a runtime's own error: report it and go on
                    path["failed"] = f"failed: {type(exc).__name__}: {str(exc).strip().splitlines()[0][:160]}"
                    traceback.print_exc(limit=2)
    return {key: min(times) for key, times in seconds.items()}


def defaults_section(sizes: tuple[str, ...], batches: tuple[int, ...], rounds: int, passes: int) -> None:
    """Every variant's default beside fp32 eager and every other offered path (module docstring, 0.)."""
    from bevmod_train import preset

    networks = RESULT.setdefault("defaults", [])
    # A fresh cache, so that the default is the one a first `bevmod eval` on this machine times now.
    os.environ["BEVMOD_CACHE"] = tempfile.mkdtemp(prefix="bevmod-bench-cache-")
    for size in sizes:
        for variant in DEFAULT_VARIANTS:
            if variant in SAME_NETWORK:
                continue  # listed with the variant whose network it is
            config = preset(size, variant).model
            width, height = config.input_size
            torch.manual_seed(0)
            checkpoint = Checkpoint(build_model(config).eval(), config, TrainingRecord(), "bench")
            with tempfile.TemporaryDirectory() as folder:
                onnx_path = Path(folder) / "model.onnx"
                started = time.perf_counter()
                export_onnx(checkpoint, onnx_path)
                export_s = time.perf_counter() - started
                paths, problems, defaults = default_paths(checkpoint, onnx_path, size, batches)
            gen = torch.Generator().manual_seed(0)
            P = torch.from_numpy(scale_projection(KITTI_P, KITTI_SIZE, config.input_size)).float()
            inputs = {
                b: {"rgb": torch.randn(b, 3, height, width, generator=gen),
                    "motion": torch.randn(b, config.motion_channels, height, width, generator=gen),
                    "P": P.expand(b, 3, 4).contiguous()}
                for b in batches
            }  # fmt: skip
            best = time_paths(paths, inputs, rounds, passes)
            baseline = next(p for p in paths if (p["runtime"], p["precision"]) == ("torch", "fp32"))
            group = f"{size} {'/'.join([v for v, same in SAME_NETWORK.items() if same == variant] + [variant])}"
            network: dict[str, Any] = {
                "size": size, "variants": [v for v in DEFAULT_VARIANTS if SAME_NETWORK.get(v, v) == variant],
                "input_size": [width, height], "export_seconds": round(export_s, 1), "paths": [], "targets": {},
                "not_run": problems,
            }  # fmt: skip
            for b in batches:
                expected = baseline["run"](inputs[b])
                base_s = best.get((baseline["name"], b))
                for path in paths:
                    if (path["name"], b) not in best:
                        continue
                    ms = 1000 * best[(path["name"], b)]
                    difference = float((path["run"](inputs[b]) - expected).abs().max())
                    entry = {key: path[key] for key in ("name", "runtime", "precision", "keeps_decisions")}
                    entry.update(default=b in path["default_at"], batch=b, ms=round(ms, 2), fps=round(1000 * b / ms, 2), max_abs_dp=difference,
                                 vs_fp32_eager=round(1000 * base_s / ms, 3) if base_s else None,
                                 note=path.get("note", ""), load=list(os.getloadavg()))  # fmt: skip
                    network["paths"].append(entry)
                    shown = f"default: {path['name']}" if entry["default"] else path["name"]
                    row(group, shown, str(b), f"{ms:.1f} ms", f"{entry['fps']:.1f} fps",
                        f"{entry['vs_fp32_eager']:.2f}x", f"max abs dp {difference:.1e} {entry['note']}")  # fmt: skip
                network["targets"][str(b)] = target(network["paths"], b)
            for path in paths:
                if "failed" in path:
                    problems[path["name"]] = path["failed"]
            for name, why in problems.items():
                row(group, name, "", "", "", "", why)
            network["default"] = {str(b): {"runtime": c.runtime, "precision": c.precision, "why": c.why}
                                  for b, c in defaults.items()}  # fmt: skip
            networks.append(network)
            print(f"{group}: {json.dumps(network['targets'])}, {load()}", flush=True)


def target(entries: list[dict[str, Any]], batch: int) -> dict[str, Any]:
    """The default against the fastest path that keeps the decisions at ``batch``, and against the fastest of all."""
    at = [e for e in entries if e["batch"] == batch]
    default = next(e for e in at if e["default"])
    keeping = max((e for e in at if e["keeps_decisions"]), key=lambda e: e["fps"])
    fastest = max(at, key=lambda e: e["fps"])
    return {
        "default": default["name"], "default_fps": default["fps"],
        "fastest_keeping_decisions": keeping["name"], "fastest_keeping_decisions_fps": keeping["fps"],
        "default_share_of_fastest": round(default["fps"] / keeping["fps"], 3),
        "within_10_percent": default["fps"] >= 0.9 * keeping["fps"],
        "fastest_of_all": fastest["name"], "fastest_of_all_fps": fastest["fps"],
    }  # fmt: skip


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
                    seconds.setdefault((name, b), []).append(best_seconds(once, passes, device))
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
            RESULT.setdefault("training", []).append(
                {"variant": variant, "how": precision, "batch": batch_size, "ms": 1000 * statistics.median(times),
                 "samples_per_s": rate, "vs_fp32_nchw": base / statistics.median(times)}
            )  # fmt: skip
            row(f"tiny training step, {variant}", precision, str(batch_size),
                f"{1000 * statistics.median(times):.0f} ms", f"{rate:.1f} samples/s",
                f"{base / statistics.median(times):.2f}x", "")  # fmt: skip


# ---------------------------------------------------------------------------- 3. flow: the stage against bare DIS


def flow_section(drives: int, frames: int, rounds: int) -> None:
    import cv2

    from benchmarks.bench_flow import _pairs, bare, stage, steps, synthetic_labels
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
        frame_steps = steps(labels, config)
    b, s = statistics.median(bare_s), statistics.median(steady_s)
    RESULT["flow"] = {
        "size": [1242, 375], "pairs": pairs, "processes": 1, "bare_dis_ms": 1000 * b / pairs,
        "stage_steady_ms": 1000 * s / pairs, "bare_fps": pairs / b, "stage_fps": pairs / s,
        "steps_cpu_ms": dict(frame_steps),
    }  # fmt: skip
    for name, ms in frame_steps:
        row("flow, one frame's steps, CPU time in one thread", name, "", f"{ms:.1f} ms", "", "", "")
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


def machine_record() -> dict[str, Any]:
    """The CPU, its vector and matrix flags, the versions and the load: what the figures depend on."""
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    lines = cpuinfo.splitlines()
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
    model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), platform.machine())
    found = {}
    for name in ("torch", "openvino", "onnxruntime", "onnx", "onnxscript", "nncf", "numpy", "opencv-python-headless"):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return {
        "cpu": model, "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "flags": sorted(f for f in flags if f.startswith(("avx", "amx", "fma", "sse4", "f16c"))),
        "bf16_native": cpu_has_bf16(), "platform": platform.platform(), "python": platform.python_version(),
        "versions": found,
    }  # fmt: skip


def background_study() -> bool:
    """Whether the long reproduction study (processes of /work/repro-venv, at nice 19) is running beside."""
    try:
        return subprocess.run(["pgrep", "-f", "repro-venv"], capture_output=True).returncode == 0
    except OSError:
        return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke run: the tiny networks, batch 1 and 2, one round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds taken in turns; medians are compared")
    parser.add_argument(
        "--passes", type=int, default=3, help="timed passes per round (one over 0.5 s a pass); the best is kept"
    )
    parser.add_argument("--sizes", nargs="+", default=["tiny", "paper"], help="presets whose sizes section 0 times")
    parser.add_argument("--network", action="store_true", help="also section 1 (NCHW, bf16 alone, torch.compile)")
    parser.add_argument("--no-compile", action="store_true", help="section 1 without torch.compile")
    parser.add_argument("--no-defaults", action="store_true")
    parser.add_argument("--no-train", action="store_true")
    parser.add_argument("--no-flow", action="store_true")
    parser.add_argument("--json", type=Path, help="write every figure here (e.g. docs/results/speed.json)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print(f"bf16 native on this CPU (AMX or AVX512-BF16): {cpu_has_bf16()}; torch threads {torch.get_num_threads()}")
    RESULT.update(
        format="bevmod.bench-speed/1", command=" ".join(["python -m benchmarks.bench_speed", *sys.argv[1:]]),
        code=code_version(), created_utc=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        machine=machine_record(), background_study={"at_start": background_study()},
        load_average={"at_start": list(os.getloadavg())},
        statistic="section 0: the best over the rounds of the best of the passes; sections 1-3: medians of rounds",
        default_rule={"fp32 on a CPU": str(choose_runtime("auto", "fp32", CPU, ModelConfig())),
                      "auto here": str(choose_runtime("auto", "auto", CPU, ModelConfig())),
                      "geometric views kept in f32 by OpenVINO": list(GEOMETRIC_VIEWS)},
    )  # fmt: skip
    started = time.perf_counter()
    if not args.no_defaults:
        sizes = ("tiny",) if args.quick else tuple(args.sizes)
        batches = (1, 2) if args.quick else (1, 16)
        defaults_section(
            sizes, batches, rounds=1 if args.quick else args.rounds, passes=1 if args.quick else args.passes
        )
    if args.network:
        network_section(ModelConfig(), (1, 16), args.rounds, passes=args.passes, compile_=not args.no_compile)
    if not args.no_train:
        train_section(("flow", "ipm", "depth"), rounds=1 if args.quick else args.rounds, steps=2 if args.quick else 8)
    if not args.no_flow:
        flow_section(*((2, 6) if args.quick else (3, 41)), rounds=1 if args.quick else args.rounds)
    total = time.perf_counter() - started
    RESULT.update(seconds=round(total), load_average={**RESULT["load_average"], "at_end": list(os.getloadavg())})
    RESULT["background_study"]["at_end"] = background_study()
    print(f"\ntotal {total:.0f} s; machine: {machine()}\n")
    print("| what | how | batch | time | rate | vs the first row of its group | note | load average |")
    print("|---|---|---|---|---|---|---|---|")
    for cells in ROWS:
        print("| " + " | ".join(cells) + " |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(RESULT, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
