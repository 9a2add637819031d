"""BEV-MODNet on this CPU: parameters, FLOPs and latency of every variant at KITTI's frame sizes.

    python -m benchmarks.bench_model            # every variant, 832x256 and 1242x375, batch 1 and 16
    python -m benchmarks.bench_model --quick    # batch 1 only, one timed pass: a first look in a few minutes
    python -m benchmarks.bench_model --variants flow-learned flow-lift

Latency is the best wall time of a forward pass over random inputs (5
passes at batch 1, one at batch 16, after a warm-up pass; the best, not the
median, because the CPU is shared and others' work only ever adds), for the
four combinations of memory format (NCHW or channels_last) and autograd mode
(``torch.no_grad`` or ``torch.inference_mode``).
FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` at batch 1
(a multiply-add is 2 FLOPs; grid_sample, pooling and scatter_add are not
counted). The paper reports 85 fps for its network on a 2016-era GPU.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable, Iterator

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.common import load_average, machine
from bevmod_core.kitti.calib import scale_projection
from bevmod_model import BEVModNet, ModelConfig, build_model

# name -> (motion, head, view transform)
VARIANTS = {
    "flow-learned": ("flow", "bev", "learned"),  # the paper's RGB + optical flow, end-to-end BEV
    "rgbprev-learned": ("rgb_prev", "bev", "learned"),  # the paper's RGB + RGB (prev)
    "rgb-learned": ("none", "bev", "learned"),  # no motion input, an ablation
    "flow-front": ("flow", "front", "none"),  # image-plane output, for the IPM baseline
    "flow-ipm": ("flow", "bev", "ipm"),  # flat-ground IPM of the feature maps inside the network
    "flow-lift": ("flow", "bev", "lift"),  # lift-splat with per-pixel depth distributions
}
SIZES = ((832, 256), (1242, 375))
KITTI_SIZE = (1242, 375)
KITTI_P = np.array([[721.5377, 0.0, 609.5593, 0.0], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]])


def config_of(name: str, size: tuple[int, int]) -> ModelConfig:
    motion, head, view = VARIANTS[name]
    return ModelConfig(motion=motion, head=head, view_transform=view, input_size=size)


def random_inputs(config: ModelConfig, batch: int, device: str = "cpu") -> tuple[torch.Tensor, ...]:
    width, height = config.input_size
    gen = torch.Generator().manual_seed(0)
    rgb = torch.randn(batch, 3, height, width, generator=gen)
    motion = torch.randn(batch, max(config.motion_channels, 1), height, width, generator=gen)
    P = torch.from_numpy(scale_projection(KITTI_P, KITTI_SIZE, config.input_size)).float().expand(batch, 3, 4)
    return rgb.to(device), motion.to(device), P.contiguous().to(device)


def forward_of(
    model: BEVModNet, rgb: torch.Tensor, motion: torch.Tensor, P: torch.Tensor
) -> Callable[[], torch.Tensor]:
    motion_or_none = None if model.config.motion == "none" else motion
    return lambda: model(rgb, motion_or_none, P)


def parameters(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def gflops(model: BEVModNet, inputs: tuple[torch.Tensor, ...]) -> float:
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        forward_of(model, *inputs)()
    return counter.get_total_flops() / 1e9


def pass_seconds(
    run: Callable[[], object], iterations: int, synchronize: Callable[[], None] = lambda: None
) -> list[float]:
    run()  # warm-up: allocation, oneDNN/cuDNN algorithm choice
    synchronize()
    times = []
    for _ in range(iterations):
        start = time.perf_counter()
        run()
        synchronize()
        times.append(time.perf_counter() - start)
    return times


@contextlib.contextmanager
def autograd_mode(inference: bool) -> Iterator[None]:
    with torch.inference_mode() if inference else torch.no_grad():
        yield


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="batch 1 only, one timed pass")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME")
    args = parser.parse_args()
    batches = (1,) if args.quick else (1, 16)
    print(machine())
    modes = ("NCHW no_grad", "NCHW inference", "CL no_grad", "CL inference")  # CL: channels_last
    print(
        f"{'variant':16} {'input':>9} {'params':>7} {'GFLOP':>6} {'batch':>5}",
        *(f"{m:>15}" for m in modes),
        "  best fps",
    )
    for name in args.variants:
        for size in SIZES:
            config = config_of(name, size)
            model = build_model(config).eval()
            flops = gflops(model, random_inputs(config, 1))
            for batch in batches:
                iterations = 1 if args.quick or batch > 1 else 5
                cells = []
                for channels_last in (False, True):
                    memory_format = torch.channels_last if channels_last else torch.contiguous_format
                    model = model.to(memory_format=memory_format)
                    rgb, motion, P = random_inputs(config, batch)
                    run = forward_of(
                        model, rgb.to(memory_format=memory_format), motion.to(memory_format=memory_format), P
                    )
                    for inference in (False, True):
                        with autograd_mode(inference):
                            cells.append(min(pass_seconds(run, iterations)))
                row = f"{name:16} {size[0]:>4}x{size[1]:<4} {parameters(model) / 1e6:>6.1f}M {flops:>6.1f} {batch:>5}"
                print(row, *(f"{t * 1000:>12.0f} ms" for t in cells), f"  {batch / min(cells):>8.2f}", flush=True)
    print(f"at the end: {load_average()}")


if __name__ == "__main__":
    main()
