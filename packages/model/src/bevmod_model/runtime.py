"""Where and how a network runs: the device, and the numeric precision of inference.

One choice of device for every command (``auto`` takes CUDA when torch sees
one). Precision: ``fp32``; ``bf16``, autocast to bfloat16 with channels-last
memory, which on CPUs with AMX or AVX512-BF16 and on CUDA GPUs with bf16 is
several times faster for the convolutions (the view transforms keep their
geometry in float32, see `bevmod_model.ipm` and the lift splat); ``auto``,
bf16 where the hardware has it, else fp32. What bf16 costs in IoU is measured
by `bevmod eval` (it scores a checkpoint at both precisions on the same frames).
"""

from __future__ import annotations

import contextlib
import functools
import platform
from collections.abc import Iterator
from pathlib import Path

import torch

from bevmod_core.errors import ConfigError

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "bf16", "auto")


def choose_device(name: str = "auto") -> torch.device:
    """``auto`` (CUDA when torch sees a GPU, else CPU), ``cpu``, ``cuda`` or ``cuda:N``; a missing GPU is refused."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name != "cpu" and not name.startswith("cuda"):
        raise ConfigError(f"device {name!r} is not one of {', '.join(DEVICES)} (or cuda:N)")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}, but torch sees no CUDA device", hint="use --device cpu or auto")
    return torch.device(name)


@functools.cache
def cpu_info(field: str) -> str:
    """The value of ``field`` ("model name", "flags", ...) in Linux's /proc/cpuinfo, for its first CPU; "" where
    there is no such file or field."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    return ""


def cpu_model() -> str:
    """The processor's model name (Linux's /proc/cpuinfo), else what the platform module knows."""
    return cpu_info("model name") or platform.processor() or platform.machine()


@functools.cache
def cpu_has_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AMX tiles or AVX512-BF16), from Linux's /proc/cpuinfo."""
    return bool(set(cpu_info("flags").split()) & {"amx_bf16", "avx512_bf16"})


def resolve_precision(name: str, device: torch.device) -> str:
    """``fp32`` or ``bf16`` for ``name`` on ``device``: ``auto`` is bf16 where the hardware has it natively."""
    if name not in PRECISIONS:
        raise ConfigError(f"precision {name!r} is not one of {', '.join(PRECISIONS)}")
    if name != "auto":
        return name
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_bf16() else "fp32"


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """The context a forward pass runs in at ``precision`` (``fp32`` or ``bf16``, resolved)."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def memory_format(device: torch.device, bf16: bool) -> torch.memory_format:
    """The layout of a network's maps: channels_last on a CPU, in fp32 as in bf16 (oneDNN's convolutions run faster
    in it: the `tiny` training step of flow 1.21x, front 1.16x, depth 1.09x on AVX2 cores in fp32, bench_speed.py)
    and with bf16 on CUDA (the cuDNN kernels that make bf16 fast want it); contiguous for fp32 and fp16 on CUDA
    (not measured there)."""
    return torch.channels_last if device.type == "cpu" or bf16 else torch.contiguous_format


@contextlib.contextmanager
def inference(device: torch.device, precision: str) -> Iterator[None]:
    """``torch.inference_mode`` and the autocast of ``precision``."""
    with torch.inference_mode(), autocast(device, precision):
        yield
