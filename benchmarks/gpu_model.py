"""BEV-MODNet on a CUDA GPU: parameters, FLOPs and latency of every variant, fp32 and bf16 autocast.

    python benchmarks/gpu_model.py              # every variant, 832x256 and 1242x375, batch 1 and 16
    python benchmarks/gpu_model.py --budget 120 # stop starting new measurements after 120 s

The same variants, sizes and FLOP count as ``bench_model.py``; on the GPU the
figures are for channels_last under ``torch.inference_mode``, in fp32 (TF32
matmuls and convolutions off, so fp32 means fp32) and under
``torch.autocast("cuda", dtype=torch.bfloat16)``, with cuDNN's autotuner on.
Each figure is the median of 20 passes after 5 warm-up passes, timed with
``torch.cuda.synchronize``. The whole run takes well under five minutes on
one H100; ``--budget`` guards it on a slower card. The paper reports 85 fps
on a 2016-era GPU (batch 1, its input size).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from collections.abc import Iterator

import torch

# bench_model.py sits beside this script, so `python benchmarks/gpu_model.py` finds it on sys.path.
from bench_model import (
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

from bevmod_model import build_model


@contextlib.contextmanager
def precision(name: str) -> Iterator[None]:
    with torch.autocast("cuda", dtype=torch.bfloat16, enabled=name == "bf16"):
        yield


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME")
    parser.add_argument("--budget", type=float, default=240.0, help="seconds after which no new measurement starts")
    parser.add_argument("--iterations", type=int, default=20)
    args = parser.parse_args()
    if not torch.cuda.is_available():
        sys.exit("no CUDA device: this benchmark needs a GPU (bench_model.py measures the CPU)")
    torch.backends.cudnn.benchmark = True
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    started = time.perf_counter()
    device = torch.device("cuda")
    props = torch.cuda.get_device_properties(device)
    print(machine())
    print(
        f"GPU: {props.name}, {props.total_memory / 2**30:.0f} GiB, CUDA {torch.version.cuda}, cuDNN {torch.backends.cudnn.version()}"
    )
    print(
        f"{'variant':16} {'input':>9} {'params':>7} {'GFLOP':>6} {'batch':>5} {'fp32':>10} {'bf16':>10} {'bf16 fps':>9} {'peak GiB':>9}"
    )
    for name in args.variants:
        for size in SIZES:
            config = config_of(name, size)
            model = build_model(config).eval()
            flops = gflops(model, random_inputs(config, 1))  # on the CPU: the counter needs no GPU
            model = model.to(device, memory_format=torch.channels_last)
            for batch in (1, 16):
                if time.perf_counter() - started > args.budget:
                    print(f"stopped: the {args.budget:.0f} s budget is spent")
                    return
                rgb, motion, P = random_inputs(config, batch, "cuda")
                run = forward_of(
                    model, rgb.to(memory_format=torch.channels_last), motion.to(memory_format=torch.channels_last), P
                )
                torch.cuda.reset_peak_memory_stats()
                seconds = {}
                with torch.inference_mode():
                    for mode in ("fp32", "bf16"):
                        with precision(mode):
                            for _ in range(4):  # more warm-up than on the CPU: cuDNN tries its algorithms
                                run()
                            seconds[mode] = statistics.median(
                                pass_seconds(run, args.iterations, torch.cuda.synchronize)
                            )
                peak = torch.cuda.max_memory_allocated() / 2**30
                print(
                    f"{name:16} {size[0]:>4}x{size[1]:<4} {parameters(model) / 1e6:>6.1f}M {flops:>6.1f} {batch:>5} "
                    f"{seconds['fp32'] * 1000:>7.2f} ms {seconds['bf16'] * 1000:>7.2f} ms {batch / seconds['bf16']:>9.1f} "
                    f"{peak:>9.2f}",
                    flush=True,
                )
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
