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

onnxruntime, openvino and nncf are optional: ``pip install 'bevmod-model[onnx]'``,
``'bevmod-model[openvino]'`` or ``'bevmod-model[int8]'``; without them, asking
for one is one line naming the extra.
"""

from __future__ import annotations

import copy
import logging
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from bevmod_core.errors import ConfigError
from bevmod_model.checkpoint import Checkpoint
from bevmod_model.config import ModelConfig
from bevmod_model.export import INPUT_NAMES, check_export, example_inputs, export_onnx, require
from bevmod_model.runtime import cpu_has_bf16, resolve_precision

RUNTIMES = ("torch", "onnxruntime", "openvino")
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

    def make(path: Path) -> Network:
        if runtime == "onnxruntime":
            return OnnxRuntimeNetwork(path, precision, device)
        geometry = checkpoint.config.view_transform in GEOMETRIC_VIEWS
        return OpenVinoNetwork(path, precision, device, calibration, keep_f32=geometry)

    if exported is not None:
        check_export(exported, checkpoint)
        return make(Path(exported))
    with tempfile.TemporaryDirectory(prefix="bevmod-export-") as folder:
        path = Path(folder) / "model.onnx"
        export_onnx(checkpoint, path)
        return make(path)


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
