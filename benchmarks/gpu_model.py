"""BEV-MODNet on a CUDA GPU: parameters, FLOPs and latency of every variant, fp32 and bf16 autocast.

    python -m benchmarks.gpu_model              # every variant, 832x256 and 1242x375, batch 1 and 16
    python -m benchmarks.gpu_model --budget 120 # stop starting new measurements after 120 s
    python -m benchmarks.gpu_model --dry-run    # no GPU: every step on the CPU with a narrow network, to check it runs

The same variants, sizes and FLOP count as ``bench_model.py``; on the GPU the
figures are for channels_last under ``torch.inference_mode``, in fp32 (TF32
matmuls and convolutions off, so fp32 means fp32) and under
``torch.autocast("cuda", dtype=torch.bfloat16)``, with cuDNN's autotuner on.
Each figure is the median of 20 passes after 5 warm-up passes, timed with
``torch.cuda.synchronize``. The whole run takes well under five minutes on
one H100; ``--budget`` guards it on a slower card. The paper reports 85 fps
on a 2016-era GPU (batch 1, its input size).

Then the paper's network (RGB + flow, 832x256) through `bevmod_model.Predictor`,
the path `bevmod eval` times and `bevmod predict` runs (inputs on the host to
probabilities on the device): fp32, bf16 autocast, bf16 + channels_last,
torch.compile of both, and the ONNX export in ONNX Runtime's CUDA provider
where onnxruntime-gpu is installed (`bench_speed.network_section`, best of
``--iterations`` passes at batch 1, of one at batch 16, in three rounds).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable, Iterator

import torch

from benchmarks.bench_model import (
    SIZES,
    VARIANTS,
    config_of,
    forward_of,
    gflops,
    machine,
    parameters,
    pass_seconds,
    random_inputs,
)
from benchmarks.bench_speed import ROWS, network_section
from bevmod_core.grid import BEVGrid
from bevmod_model import ModelConfig, build_model


@contextlib.contextmanager
def precision(name: str, device: torch.device) -> Iterator[None]:
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=name == "bf16"):
        yield


def narrow(config: ModelConfig) -> ModelConfig:
    """--dry-run: the same variant, small enough to run every step on a CPU in seconds."""
    return dataclasses.replace(
        config,
        input_size=(128, 64),
        encoder_width=8,
        decoder_widths=(8,) * 5,
        grid=BEVGrid(cell=1.0),
        lift_depth_bins=4,
    )


def variants_table(
    args: argparse.Namespace, device: torch.device, iterations: int, synchronize: Callable[[], None], started: float
) -> None:
    """Each variant's module alone, channels_last, fp32 and bf16, until the time budget is spent."""
    print(
        f"{'variant':16} {'input':>9} {'params':>7} {'GFLOP':>6} {'batch':>5} {'fp32':>10} {'bf16':>10} {'bf16 fps':>9} {'peak GiB':>9}"
    )
    for name in args.variants:
        for size in SIZES[:1] if args.dry_run else SIZES:
            config = narrow(config_of(name, size)) if args.dry_run else config_of(name, size)
            model = build_model(config).eval()
            flops = gflops(model, random_inputs(config, 1))  # on the CPU: the counter needs no GPU
            model = model.to(device, memory_format=torch.channels_last)
            for batch in (1, 16):
                if time.perf_counter() - started > args.budget:
                    print(f"stopped: the {args.budget:.0f} s budget is spent")
                    return
                rgb, motion, P = random_inputs(config, batch, device.type)
                run = forward_of(
                    model, rgb.to(memory_format=torch.channels_last), motion.to(memory_format=torch.channels_last), P
                )
                if device.type == "cuda":
                    torch.cuda.reset_peak_memory_stats()
                seconds = {}
                with torch.inference_mode():
                    for mode in ("fp32", "bf16"):
                        with precision(mode, device):
                            for _ in range(4 if device.type == "cuda" else 0):  # cuDNN tries its algorithms
                                run()
                            seconds[mode] = statistics.median(pass_seconds(run, iterations, synchronize))
                peak = torch.cuda.max_memory_allocated() / 2**30 if device.type == "cuda" else 0.0
                print(
                    f"{name:16} {size[0]:>4}x{size[1]:<4} {parameters(model) / 1e6:>6.1f}M {flops:>6.1f} {batch:>5} "
                    f"{seconds['fp32'] * 1000:>7.2f} ms {seconds['bf16'] * 1000:>7.2f} ms {batch / seconds['bf16']:>9.1f} "
                    f"{peak:>9.2f}",
                    flush=True,
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME")
    parser.add_argument("--budget", type=float, default=240.0, help="seconds after which no new measurement starts")
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--dry-run", action="store_true", help="on the CPU, narrow networks, one pass: a check")
    parser.add_argument("--no-compile", action="store_true", help="skip torch.compile in the Predictor table")
    args = parser.parse_args()
    if not torch.cuda.is_available() and not args.dry_run:
        sys.exit("no CUDA device: this benchmark needs a GPU (bench_model.py measures the CPU; --dry-run checks it)")
    torch.backends.cudnn.benchmark = True
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    started = time.perf_counter()
    device = torch.device("cpu" if args.dry_run else "cuda")
    iterations = 1 if args.dry_run else args.iterations
    synchronize = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    print(machine())
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        print(
            f"GPU: {props.name}, {props.total_memory / 2**30:.0f} GiB, CUDA {torch.version.cuda}, "
            f"cuDNN {torch.backends.cudnn.version()}"
        )
    else:
        print("dry run on the CPU with narrow networks: the figures check the script, they measure nothing")
    variants_table(args, device, iterations, synchronize, started)
    print(f"\nthe Predictor path (what bevmod eval times), {time.perf_counter() - started:.0f} s in")
    paper = narrow(ModelConfig()) if args.dry_run else ModelConfig()
    network_section(paper, (1, 2) if args.dry_run else (1, 16), 1 if args.dry_run else 3, iterations,
                    not args.no_compile, device)  # fmt: skip
    print("\n| what | how | batch | time | rate | vs fp32 | note | load average |\n|---|---|---|---|---|---|---|---|")
    for cells in ROWS:
        print("| " + " | ".join(cells) + " |")
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
