"""The exported network in another runtime, called as the torch network is: ``net(rgb, motion, P) -> logits``.

    torch        the checkpoint's own module (`bevmod_model.runtime`: fp32, or bf16 autocast + channels_last)
    onnxruntime  ONNX Runtime, fp32; CUDA where ``device`` is cuda and the CUDA provider is installed
    openvino     OpenVINO on the CPU: fp32, or bf16 through its inference precision hint (AMX, AVX512-BF16), or
                 int8: convolutions quantized after training by NNCF on calibration batches (`quantize_int8`),
                 the other layers in bf16 where the CPU computes it, else f32. A view transform that computes
                 cells from P (ipm, lift) keeps f32 in OpenVINO: bf16 is refused, int8 runs the rest in f32

Both take the file `bevmod_model.export.export_onnx` writes, checked against
the checkpoint (`check_export`), or export the checkpoint to a temporary file
themselves. Inputs and outputs are torch tensors, so `bevmod_model.Predictor`
keeps the one path (flow, inputs, sigmoid, IPM, threshold) for every runtime.
The runtimes use as many threads as torch does, so that timings compare.

``auto`` (`choose_runtime`) takes the fastest of them that keeps the decisions: in fp32 on a CPU, the fastest of
the runtimes installed for this network at the batch it runs at, timed once on this CPU and remembered
(`fastest_fp32`); torch elsewhere (the rule and what measured it: `choose_runtime`). A network that `auto` (or
``exported=None``) puts in another runtime is exported once per checkpoint and kept in the export cache
(`cached_export`), so that a second `bevmod eval` or `bevmod predict` of it starts at once.

onnxruntime, openvino and nncf are optional: ``pip install 'bevmod-model[onnx]'``,
``'bevmod-model[openvino]'`` or ``'bevmod-model[int8]'``; without them, asking
for one is one line naming the extra (the `bevmod` command installs onnxruntime and openvino).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import logging
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import BevmodError, ConfigError
from bevmod_model import __version__
from bevmod_model.checkpoint import Checkpoint
from bevmod_model.config import ModelConfig
from bevmod_model.export import (
    INPUT_NAMES,
    ExportError,
    check_export,
    example_inputs,
    export_onnx,
    require,
    weights_digest,
)
from bevmod_model.runtime import cpu_has_bf16, cpu_info, cpu_model, inference, memory_format, resolve_precision

RUNTIMES = ("torch", "onnxruntime", "openvino")
AUTO = "auto"  # `choose_runtime`'s rule
EXTRAS = {"onnxruntime": "onnx", "openvino": "openvino"}
INT8 = "int8"  # a precision of runtime openvino only: the network quantized after training (`quantize_int8`)
Network = Callable[[Tensor, Tensor | None, Tensor | None], Tensor]
Calibration = Sequence[dict[str, Tensor]]  # batches of network inputs (rgb, motion, P) that int8 calibrates on
# View transforms that compute BEV cells from P. OpenVINO's bf16 hint computes every float layer in bf16, that
# geometry included (torch keeps it in float32): in bf16 the lift splat's cells moved (the demo's depth model in
# int8 with the rest in bf16: moving IoU 9.6 -> 4.0 % on 8 test drives), so in OpenVINO these keep f32 for every
# layer that int8 does not quantize.
GEOMETRIC_VIEWS = ("ipm", "lift")


def runtime_precision(runtime: str, precision: str, device: torch.device, config: ModelConfig | None = None) -> str:
    """``fp32``, ``bf16`` or ``int8`` for ``precision`` in ``runtime`` on ``device`` for a network of ``config``
    (None: any); what it cannot do is refused."""
    if runtime not in RUNTIMES:
        raise ConfigError(f"runtime {runtime!r} is not one of {', '.join(RUNTIMES)}")
    if precision == INT8 and runtime != "openvino":
        raise ConfigError(
            f"--precision int8 runs in OpenVINO only, not in {runtime}", hint="use --runtime openvino --precision int8"
        )
    if runtime == "openvino" and device.type != "cpu":
        raise ConfigError(f"--runtime openvino runs on the CPU here, not on {device}", hint="use --device cpu")
    if precision == INT8:
        return INT8
    resolved = resolve_precision(precision, device)
    if runtime == "onnxruntime" and resolved == "bf16":
        if precision == "auto":
            return "fp32"
        raise ConfigError(
            "--runtime onnxruntime runs the exported network in fp32",
            hint="use --precision fp32, or bf16 with --runtime openvino or torch",
        )
    if runtime == "openvino" and resolved == "bf16" and config is not None and config.view_transform in GEOMETRIC_VIEWS:
        if precision == "auto":
            return "fp32"
        raise ConfigError(
            f"--runtime openvino --precision bf16 would compute view transform {config.view_transform!r}'s geometry "
            "in bf16, which misplaces BEV cells",
            hint="use --runtime torch --precision bf16 (geometry kept in float32), or openvino fp32 or int8",
        )
    return resolved


@dataclass(frozen=True)
class RuntimeChoice:
    """Where a network runs: the runtime, its precision (resolved), and why, in words for a report."""

    runtime: str
    precision: str
    why: str

    def __str__(self) -> str:
        return f"{self.runtime} {self.precision} ({self.why})"


def choose_runtime(
    runtime: str, precision: str, device: torch.device, config: ModelConfig | None = None
) -> RuntimeChoice:
    """The runtime and precision for ``runtime`` (``auto`` or one of `RUNTIMES`) at ``precision`` on ``device``.

    ``auto`` takes the fastest runtime installed that keeps the decisions (benchmarks/bench_speed.py measures
    every path of every variant at batch 1 and 16, the tiny and the paper's sizes, docs/speed.md):

    - int8 (asked for) runs in OpenVINO, the only runtime that has it.
    - On CUDA: torch (OpenVINO runs on the CPU here; ONNX Runtime's CUDA provider was never measured faster).
    - bf16 (``auto`` on a CPU or GPU with native bf16, or asked for): torch, bf16 autocast + channels-last, which
      keeps the view transforms' geometry in float32. OpenVINO's bf16 computes that geometry in bf16 too (refused
      for ipm and lift, `GEOMETRIC_VIEWS`) and was never scored against fp32 on held-out drives for the others.
    - fp32 on a CPU: runtime ``auto``, to be timed (`fastest_fp32`, which `Predictor` calls): every runtime
      computes every layer in f32, so the decisions are torch's within float rounding, and none is fastest
      everywhere (on AVX2 cores OpenVINO led for most networks, ONNX Runtime for some at batch 1, torch for one
      at batch 16). Torch alone where no exported runtime is installed.
    """
    if runtime != AUTO:
        return RuntimeChoice(runtime, runtime_precision(runtime, precision, device, config), f"--runtime {runtime}")
    if precision == INT8:
        resolved = runtime_precision("openvino", precision, device, config)
        return RuntimeChoice("openvino", resolved, "auto: --precision int8 runs in OpenVINO only")
    resolved = resolve_precision(precision, device)
    if device.type != "cpu":
        return RuntimeChoice("torch", resolved, f"auto: torch on {device.type} (OpenVINO runs on the CPU only)")
    if resolved == "bf16":
        why = "bf16 is native on this CPU" if precision == AUTO else "bf16 was asked for"
        return RuntimeChoice("torch", "bf16", f"auto: {why}, and torch's autocast keeps the geometry in float32")
    candidates = installed_runtimes()
    if candidates == ("torch",):
        why = "auto: no exported runtime is installed, which are faster on a CPU (pip install 'bevmod-model[openvino]')"
        return RuntimeChoice("torch", "fp32", why)
    return RuntimeChoice(AUTO, "fp32", f"auto: the fastest of {', '.join(candidates)} in fp32, timed on this CPU")


def installed_runtimes() -> tuple[str, ...]:
    """The runtimes that can run a network here in fp32: torch, and those installed with the ONNX exporter."""
    exporter = all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxscript"))
    return tuple(r for r in RUNTIMES if r == "torch" or (exporter and importlib.util.find_spec(r) is not None))


def fastest_fp32(
    checkpoint: Checkpoint, batch: int, exported: str | Path | None = None
) -> tuple[RuntimeChoice, Network | None]:
    """The fastest fp32 runtime installed for ``checkpoint``'s network at ``batch`` frames per call on this CPU.

    Each runtime is timed once, in turns, on random inputs (seconds for the tiny networks, a minute or two at the
    paper's size and batch 16), and the winner is kept in the cache (`runtime_cache`) under what the time depends
    on: the network's configuration (not its weights), the batch, the CPU, the threads and the runtimes'
    versions. ``BEVMOD_CACHE=`` (empty) or deleting the file times it again. Returns the choice and, when it was
    timed now, the winner's network in an exported runtime (None: the caller opens it).
    """
    candidates = installed_runtimes()
    key = _choice_key(checkpoint.config, batch, candidates)
    folder = runtime_cache()
    known = _read_choice(folder / f"{key}.json", candidates) if folder else None
    if known is not None:
        return RuntimeChoice(known["runtime"], "fp32", _timed_why(known["fps"], batch, cached=True)), None
    logging.getLogger(__name__).warning(
        "timing %s once for this network at batch %d on this CPU, to run the fastest", ", ".join(candidates), batch
    )
    rgb, motion, P = example_inputs(checkpoint.config, batch)
    layout = memory_format(torch.device("cpu"), bf16=False)
    module = checkpoint.model.to(memory_format=layout).eval()  # type: ignore[call-overload]
    rgb_torch = rgb.contiguous(memory_format=layout)
    motion_torch = None if motion is None else motion.contiguous(memory_format=layout)

    def run_torch() -> Tensor:
        with inference(torch.device("cpu"), "fp32"):
            return module(rgb_torch, motion_torch, P)

    calls: dict[str, Callable[[], Tensor]] = {"torch": run_torch}
    networks: dict[str, Network] = {}
    with onnx_file(checkpoint, exported) as path:
        for runtime in candidates[1:]:
            networks[runtime] = open_exported(checkpoint, path, runtime, "fp32", torch.device("cpu"))
            calls[runtime] = functools.partial(networks[runtime], rgb, motion, P)
        seconds = seconds_per_call(calls)
    fps = {runtime: round(batch / s, 2) for runtime, s in seconds.items()}
    fastest = max(fps, key=fps.__getitem__)
    if folder is not None:
        _write_choice(folder / f"{key}.json", {"runtime": fastest, "fps": fps, "batch": batch, "key": key})
    return RuntimeChoice(fastest, "fp32", _timed_why(fps, batch, cached=False)), networks.get(fastest)


def seconds_per_call(
    calls: Mapping[str, Callable[[], object]], rounds: int = 4, budget_s: float = 0.25
) -> dict[str, float]:
    """Each call's best seconds over ``rounds`` blocks taken in turns. Others' work on a shared CPU only ever adds,
    and comes and goes in phases of about a second, so the best is kept and the turns spread each call over the
    phases. A block's first call pays for the previous runtime's threads, still spinning on the same cores: where
    it takes under ``budget_s``, the calls after it are timed for ``budget_s`` instead."""
    for call in calls.values():
        call()
    best = dict.fromkeys(calls, float("inf"))
    for _ in range(rounds):
        for name, call in calls.items():
            durations = [_seconds(call)]
            if durations[0] < budget_s:
                started, durations = time.perf_counter(), []
                while not durations or time.perf_counter() - started < budget_s:
                    durations.append(_seconds(call))
            best[name] = min(best[name], *durations)
    return best


def _seconds(call: Callable[[], object]) -> float:
    began = time.perf_counter()
    call()
    return time.perf_counter() - began


def _timed_why(fps: dict[str, float], batch: int, cached: bool) -> str:
    figures = ", ".join(f"{runtime} {f:.1f}" for runtime, f in sorted(fps.items(), key=lambda item: -item[1]))
    when = "timed on this CPU earlier (the runtime cache)" if cached else "timed on this CPU now"
    return f"auto: the fastest fp32 runtime at batch {batch}, {when}: frames/s {figures}"


def _choice_key(config: ModelConfig, batch: int, candidates: tuple[str, ...]) -> str:
    versions: dict[str, str | None] = {}
    for name in candidates:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return hashlib.sha256(
        json.dumps([config.to_dict(), batch, cpu_model(), cpu_info("flags"), torch.get_num_threads(), versions,
                    __version__],
                   default=str).encode()
    ).hexdigest()[:32]  # fmt: skip


def _read_choice(path: Path, candidates: tuple[str, ...]) -> dict[str, Any] | None:
    try:
        known = json.loads(path.read_text())
        if known["runtime"] in candidates and isinstance(known["fps"], dict):
            return known
    except (OSError, ValueError, KeyError, TypeError):  # absent, cut short or foreign: timed again
        pass
    return None


def _write_choice(path: Path, choice: dict[str, Any]) -> None:
    # An unwritable cache is no reason to fail: the runtimes are timed again next time.
    with contextlib.suppress(BevmodError, OSError), atomic_path(path) as partial:
        partial.write_text(json.dumps(choice, indent=1) + "\n")


def open_network(
    checkpoint: Checkpoint,
    runtime: str,
    precision: str,
    device: torch.device,
    exported: str | Path | None = None,
    calibration: Calibration | None = None,
) -> Network:
    """``checkpoint``'s network in ``runtime`` (not "torch") at ``precision`` (resolved by `runtime_precision`).

    ``exported``: a file `bevmod export` made from this checkpoint (refused if it is another's); None exports the
    checkpoint to a temporary file, removed once the runtime has read it. ``calibration``: what int8 calibrates on.
    """
    require(runtime, EXTRAS[runtime], f"--runtime {runtime}")
    if precision == INT8:
        require("nncf", "int8", "--precision int8")
        if not calibration:
            raise ConfigError(
                "--precision int8 needs calibration frames to quantize the network on",
                hint="bevmod eval takes them from the checkpoint's training drives",
            )
    with onnx_file(checkpoint, exported) as path:
        return open_exported(checkpoint, path, runtime, precision, device, calibration)


def open_exported(
    checkpoint: Checkpoint,
    path: Path,
    runtime: str,
    precision: str,
    device: torch.device,
    calibration: Calibration | None = None,
) -> Network:
    """The ONNX file ``path`` of ``checkpoint`` in ``runtime`` at ``precision``."""
    if runtime == "onnxruntime":
        return OnnxRuntimeNetwork(path, precision, device)
    geometry = checkpoint.config.view_transform in GEOMETRIC_VIEWS
    return OpenVinoNetwork(path, precision, device, calibration, keep_f32=geometry)


@contextmanager
def onnx_file(checkpoint: Checkpoint, exported: str | Path | None = None) -> Iterator[Path]:
    """``checkpoint``'s network as an ONNX file while the context lasts: ``exported`` (a file `bevmod export`
    made, refused if it is another checkpoint's), else the export cache's, else a temporary file."""
    if exported is not None:
        check_export(exported, checkpoint)
        yield Path(exported)
        return
    cached = cached_export(checkpoint)
    if cached is not None:
        yield cached
        return
    with tempfile.TemporaryDirectory(prefix="bevmod-export-") as folder:
        path = Path(folder) / "model.onnx"
        export_onnx(checkpoint, path)
        yield path


def export_cache() -> Path | None:
    """The folder of `cached_export`: ``$BEVMOD_CACHE/exports``, else ``$XDG_CACHE_HOME/bevmod/exports`` or
    ``~/.cache/bevmod/exports``; ``BEVMOD_CACHE`` empty turns the cache off (None)."""
    return _cache_folder("exports")


def runtime_cache() -> Path | None:
    """The folder of `fastest_fp32`'s choices, beside the export cache (``runtimes``); None where that is off."""
    return _cache_folder("runtimes")


def _cache_folder(name: str) -> Path | None:
    root = os.environ.get("BEVMOD_CACHE")
    if root == "":
        return None
    if root is None:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "bevmod")
    return Path(root) / name


def cached_export(checkpoint: Checkpoint) -> Path | None:
    """``checkpoint``'s network exported to ONNX in the export cache (made there the first time, tens of seconds);
    None where there is no cache or it cannot be written (the caller exports to a temporary file then).

    The file is named after the weights, the configuration, the threshold and the versions of bevmod-model and
    torch that export it, so another checkpoint or another exporter never finds it; it is still checked
    against the checkpoint (`check_export`) before use, and made anew where it is not this checkpoint's.
    """
    folder = export_cache()
    if folder is None:
        return None
    key = hashlib.sha256(
        json.dumps(
            [weights_digest(checkpoint.model), checkpoint.config.to_dict(), repr(checkpoint.record.threshold),
             __version__, torch.__version__],
            default=str,
        ).encode()
    ).hexdigest()[:32]  # fmt: skip
    path = folder / f"{key}.onnx"
    if path.is_file():
        try:
            check_export(path, checkpoint)
            return path
        except BevmodError:  # a file cut short or of another checkpoint: made anew below
            pass
    try:
        export_onnx(checkpoint, path)
    except (BevmodError, OSError) as exc:
        if isinstance(exc, ExportError):
            raise
        return None  # an unwritable cache is no reason to fail: the caller exports to a temporary file
    return path


def finite(logits: Tensor) -> Tensor:
    """The logits, or one line saying why an exported network gave NaN (its lift splat's guard on P, see export)."""
    if not torch.isfinite(logits).all():
        raise ConfigError(
            "the exported network gave non-finite logits (an export of view transform 'lift' for a level camera "
            "gives NaN for a P that is not a level camera without skew)",
            hint="check the inputs and the calibration, or use --runtime torch for such a camera",
        )
    return logits


def feed(names: list[str], rgb: Tensor, motion: Tensor | None, P: Tensor | None) -> dict[str, np.ndarray]:
    """The graph's inputs as contiguous float32 arrays on the host."""
    given = dict(zip(INPUT_NAMES, (rgb, motion, P), strict=True))
    missing = [name for name in names if given[name] is None]
    if missing:
        raise ValueError(f"the exported network takes {', '.join(names)}; {', '.join(missing)} not given")
    return {name: np.ascontiguousarray(given[name].detach().float().cpu().numpy()) for name in names}  # type: ignore[union-attr]


class OnnxRuntimeNetwork:
    """An exported network in an ONNX Runtime session."""

    runtime = "onnxruntime"

    def __init__(self, path: Path, precision: str, device: torch.device):
        ort = require("onnxruntime", "onnx", "--runtime onnxruntime")
        assert precision == "fp32", precision
        options = ort.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        providers = ["CPUExecutionProvider"]
        if device.type == "cuda":
            if "CUDAExecutionProvider" not in ort.get_available_providers():
                raise ConfigError(
                    "--runtime onnxruntime on CUDA needs ONNX Runtime's CUDA provider",
                    hint="pip install onnxruntime-gpu, or use --device cpu",
                )
            providers.insert(0, "CUDAExecutionProvider")
        self.session = ort.InferenceSession(str(path), options, providers=providers)
        self.names = [i.name for i in self.session.get_inputs()]
        self.precision, self.device = precision, device

    def __call__(self, rgb: Tensor, motion: Tensor | None = None, P: Tensor | None = None) -> Tensor:
        (logits,) = self.session.run(None, feed(self.names, rgb, motion, P))
        return finite(torch.from_numpy(logits))


class OpenVinoNetwork:
    """An exported network compiled by OpenVINO for the CPU, at fp32, bf16 (its inference precision hint) or int8."""

    runtime = "openvino"

    def __init__(
        self,
        path: Path,
        precision: str,
        device: torch.device,
        calibration: Calibration | None = None,
        keep_f32: bool = False,
    ):
        ov = require("openvino", "openvino", "--runtime openvino")
        core = ov.Core()
        model = core.read_model(str(path))
        if precision == INT8:
            assert calibration, "int8 needs calibration batches"
            model = quantize_int8(model, calibration)
        # Explicit f32: on a CPU with AMX OpenVINO would otherwise run bf16 of its own accord. int8 runs the
        # layers it does not quantize in bf16 where the CPU has it (faster than f32 there, measured by bench_speed),
        # unless ``keep_f32`` (a view transform's geometry, GEOMETRIC_VIEWS).
        assert not (keep_f32 and precision == "bf16"), "runtime_precision refuses bf16 for these networks"
        in_bf16 = precision == "bf16" or (precision == INT8 and cpu_has_bf16() and not keep_f32)
        config = {
            "INFERENCE_PRECISION_HINT": "bf16" if in_bf16 else "f32",
            "INFERENCE_NUM_THREADS": torch.get_num_threads(),
            "PERFORMANCE_HINT": "LATENCY",
        }
        self.compiled = core.compile_model(model, "CPU", config)
        self.request = self.compiled.create_infer_request()
        self.names = [port.get_any_name() for port in self.compiled.inputs]
        self.precision, self.device = precision, device

    def __call__(self, rgb: Tensor, motion: Tensor | None = None, P: Tensor | None = None) -> Tensor:
        result = self.request.infer(feed(self.names, rgb, motion, P))
        return finite(
            torch.from_numpy(np.array(result[self.compiled.output(0)]))
        )  # a copy: the request reuses its buffer


def quantize_int8(model: Any, calibration: Calibration) -> Any:
    """An OpenVINO model with its convolutions in int8: NNCF's post-training quantization on ``calibration``.

    Weights per channel, activations per tensor, ranges from the calibration batches. Only convolutions and
    deconvolutions are quantized: the view transforms' geometry (rays from P, the IPM sampling grid, the splat's
    depth weights) stays in float, as it does under bf16 autocast.
    """
    nncf = require("nncf", "int8", "--precision int8")
    names = [port.get_any_name() for port in model.inputs]
    data = [feed(names, b["rgb"], b.get("motion"), b["P"]) for b in calibration]
    float_types = sorted({op.get_type_name() for op in model.get_ops()} - QUANTIZED_TYPES)
    log = logging.getLogger("nncf")
    level = log.level
    log.setLevel(logging.ERROR)  # NNCF logs its steps and progress bars at INFO
    try:
        return nncf.quantize(
            model,
            nncf.Dataset(data),
            subset_size=sum(len(d["rgb"]) for d in data),
            ignored_scope=nncf.IgnoredScope(types=float_types, validate=False),
        )
    finally:
        log.setLevel(level)


QUANTIZED_TYPES = {"Convolution", "ConvolutionBackpropData", "GroupConvolution"}  # OpenVINO's op type names


def probability_difference(checkpoint: Checkpoint, network: Network, batch: int = 2) -> float:
    """Largest |p_runtime - p_torch| of the sigmoid probabilities on random inputs, torch in fp32 eager."""
    reference = copy.deepcopy(checkpoint.model).float().cpu().eval()
    rgb, motion, P = example_inputs(checkpoint.config, batch)
    with torch.inference_mode():
        expected = torch.sigmoid(reference(rgb, motion, P))
        return float((torch.sigmoid(network(rgb, motion, P).float()) - expected).abs().max())
