"""Export a checkpoint's network to ONNX, for ONNX Runtime, OpenVINO, TensorRT or an embedded runtime.

The graph is the torch network's ``forward(rgb, motion, P) -> logits`` in
float32, traced by PyTorch's dynamo exporter (``torch.onnx.export(...,
dynamo=True)``; the legacy TorchScript exporter refuses the learned view
transform's adaptive pooling):

    inputs   rgb (batch, 3, H, W), motion (batch, 2|3, H, W) (absent for motion "none"), P (batch, 3, 4)
    output   logits (batch, 2, rows, cols), or (batch, 2, H, W) for head "front"

The batch axis is dynamic. ``P`` is an input of the graph, not baked in, so
one file serves any camera: the view transforms "ipm" and "lift" use it, the
others ignore it (it is still an input, so every exported network takes the
same three). The sigmoid, the IPM of a front-view head and the threshold stay
outside, in `bevmod_model.Predictor`, the one inference path.

The file's ``metadata_props`` carry what a runtime needs to refuse a
mismatched pair (`check_export`): the model configuration, a digest of the
weights, the training record (threshold and provenance included), the
checkpoint it came from and the code and versions that exported it.

Three changes for the exporter, each giving torch's results. The learned
view transform's adaptive pooling becomes two products with constant
matrices (`ExportableResampleToBEV`: the exporter's own decomposition is slow
in the runtimes). In view transform "lift", torch chooses its splat by looking
at P's values, which a graph with P as an input cannot do: the export fixes
the path (`ExportableLiftSplat`): the fast column splat for a level camera,
with a guard that gives NaN for a P it does not fit, the general one for a
pitched camera. And the inverse of P's 3x3 part is decomposed into adjugate /
determinant (`inverse_3x3`: ONNX has no matrix inverse).
"""

from __future__ import annotations

import contextlib
import copy
import datetime as dt
import hashlib
import importlib.util
import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, InputError, StaleArtifactError
from bevmod_core.grid import BEVGrid
from bevmod_core.provenance import code_version, sha256_file, versions
from bevmod_model import __version__
from bevmod_model.checkpoint import Checkpoint, config_differences
from bevmod_model.config import STRIDES, ModelConfig, downsampled
from bevmod_model.model import BEVModNet
from bevmod_model.record import TrainingRecord
from bevmod_model.views import LiftSplat, ResampleToBEV

EXPORT_FORMAT = "bevmod.onnx-export/1"
INPUT_NAMES = ("rgb", "motion", "P")
OUTPUT_NAME = "logits"


class MissingExtraError(ConfigError):
    """An optional package (an extra of bevmod-model) is needed and not installed."""


def require(module: str, extra: str, purpose: str) -> Any:
    """Import ``module``, or say in one line which extra of bevmod-model installs it."""
    if importlib.util.find_spec(module) is None:
        raise MissingExtraError(
            f"{purpose} needs the Python package {module!r}, which is not installed",
            hint=f"pip install 'bevmod-model[{extra}]'",
        )
    return importlib.import_module(module)


class ExportError(ConfigError):
    """A network the ONNX exporter cannot express; the message says why."""


@dataclass(frozen=True)
class ExportMetadata:
    """What an exported file says about itself (its ``metadata_props``)."""

    config: ModelConfig
    record: TrainingRecord
    weights_sha256: str
    checkpoint: dict[str, Any]  # path, sha256 of the file, the bevmod-model version that wrote it
    export: dict[str, Any]  # the code and versions that exported it, the graph's inputs and output, when

    def to_props(self) -> dict[str, str]:
        return {
            "bevmod.format": EXPORT_FORMAT,
            "bevmod.model_config": json.dumps(self.config.to_dict()),
            "bevmod.threshold": repr(self.record.threshold),
            "bevmod.record": json.dumps(self.record.to_dict(), default=str),
            "bevmod.weights_sha256": self.weights_sha256,
            "bevmod.checkpoint": json.dumps(self.checkpoint),
            "bevmod.export": json.dumps(self.export),
        }

    @classmethod
    def from_props(cls, props: dict[str, str], path: Path) -> ExportMetadata:
        if props.get("bevmod.format") != EXPORT_FORMAT:
            raise InputError(
                f"not a bevmod ONNX export (format {props.get('bevmod.format')!r}, expected {EXPORT_FORMAT!r})",
                path,
                hint="make one with `bevmod export CHECKPOINT --out model.onnx`",
            )
        try:
            return cls(
                config=ModelConfig.from_dict(json.loads(props["bevmod.model_config"])),
                record=TrainingRecord.from_dict(json.loads(props["bevmod.record"])),
                weights_sha256=props["bevmod.weights_sha256"],
                checkpoint=json.loads(props["bevmod.checkpoint"]),
                export=json.loads(props["bevmod.export"]),
            )
        except (KeyError, ValueError, ConfigError) as exc:
            why = exc.message if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
            raise StaleArtifactError(f"its bevmod metadata is not one this bevmod-model reads: {why}", path) from None


def weights_digest(model: nn.Module) -> str:
    """sha256 of the state dict (names and tensor bytes, in order): the identity of the weights, not of a file."""
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def export_onnx(
    checkpoint: Checkpoint, out: str | Path, source: str | Path | None = None, opset: int | None = None
) -> ExportMetadata:
    """Write ``checkpoint``'s network to ``out`` as ONNX (atomically); ``source`` is its file, for the provenance."""
    require("onnxscript", "onnx", "exporting to ONNX")
    onnx = require("onnx", "onnx", "exporting to ONNX")
    out = Path(out)
    config = checkpoint.config
    net = exportable(checkpoint.model)
    args = example_inputs(config, batch=2)  # batch 2: a batch of 1 would be specialised as a constant
    batch = torch.export.Dim("batch", min=1)
    names = [n for n, a in zip(INPUT_NAMES, args, strict=True) if a is not None]
    shapes = tuple(None if a is None else {0: batch} for a in args)
    log = io.StringIO()  # the exporter prints its steps; a failure's reason is in the exception
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(log):
            warnings.simplefilter("ignore")
            traced = torch.export.export(net, args, dynamic_shapes=shapes)
            # ONNX has no matrix inverse: lift's inverse of P's 3x3 part becomes adjugate / determinant.
            traced = traced.run_decompositions({torch.ops.aten.linalg_inv.default: inverse_3x3})
            program = torch.onnx.export(
                traced, dynamo=True, input_names=names, output_names=[OUTPUT_NAME], opset_version=opset, verbose=False
            )
    except (torch.onnx.OnnxExporterError, RuntimeError, NotImplementedError) as exc:  # torch.export's own errors too
        raise ExportError(f"this network ({describe(config)}) cannot be exported to ONNX: {reason(exc)}") from None
    assert program is not None
    proto = program.model_proto
    metadata = ExportMetadata(
        config=config,
        record=checkpoint.record,
        weights_sha256=weights_digest(checkpoint.model),
        checkpoint={
            "path": None if source is None else str(source),
            "sha256": None if source is None else sha256_file(Path(source)),
            "written_by": checkpoint.bevmod_version,
        },
        export={
            "bevmod_model_version": __version__,
            "code": code_version(),
            "versions": versions(),
            "opset": next((o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")), None),
            "inputs": names,
            "output": OUTPUT_NAME,
            "dynamic_axes": {name: {"0": "batch"} for name in names},
            "P": "a graph input (batch, 3, 4), camera-2 points to input pixels; used by ipm and lift only",
            "lift_splat": lift_splat(config),
            "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        },
    )
    for value in (*proto.graph.input, *proto.graph.output):  # the exporter names the axis after its symbol (s22)
        value.type.tensor_type.shape.dim[0].dim_param = "batch"
    onnx.helper.set_model_props(proto, metadata.to_props())
    proto.producer_name, proto.producer_version = "bevmod-model", __version__
    with atomic_path(out) as tmp:
        onnx.save(proto, str(tmp))
    return metadata


def read_metadata(path: str | Path) -> ExportMetadata:
    """The bevmod metadata of an exported file; a missing, unreadable or foreign file is one `InputError`."""
    onnx = require("onnx", "onnx", "reading an ONNX file")
    path = Path(path)
    if not path.is_file():
        raise InputError("ONNX file does not exist", path, hint="make one with `bevmod export CHECKPOINT --out FILE`")
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # protobuf's DecodeError and onnx's own errors share no base
        raise InputError(f"not a readable ONNX file ({type(exc).__name__})", path) from None
    return ExportMetadata.from_props({p.key: p.value for p in proto.metadata_props}, path)


def check_export(path: str | Path, checkpoint: Checkpoint) -> ExportMetadata:
    """Refuse an exported file that is not ``checkpoint``'s network (configuration, weights or threshold differ)."""
    path = Path(path)
    metadata = read_metadata(path)
    differences = config_differences(metadata.config, checkpoint.config)
    if metadata.weights_sha256 != weights_digest(checkpoint.model):
        differences.append("the weights differ")
    if metadata.record.threshold != checkpoint.record.threshold:
        differences.append(f"threshold {metadata.record.threshold:g} != {checkpoint.record.threshold:g}")
    if differences:
        made_from = metadata.checkpoint.get("path") or "another checkpoint"
        raise StaleArtifactError(
            f"this export is not the checkpoint's network ({'; '.join(differences)}); it was made from {made_from}",
            path,
            hint="export this checkpoint again with `bevmod export`, or give the checkpoint it was made from",
        )
    return metadata


def lift_splat(config: ModelConfig) -> str | None:
    """Which splat an export of view transform "lift" holds (`ExportableLiftSplat`), in words; None for the others."""
    if config.view_transform != "lift":
        return None
    if config.pitch == 0:
        return "columns: P must be a level camera without skew (a rectified camera's); another gives NaN logits"
    return "general: every P"


def describe(config: ModelConfig) -> str:
    return f"motion {config.motion!r}, head {config.head!r}, view transform {config.view_transform!r}"


def reason(exc: BaseException) -> str:
    """The innermost cause's first line: what the exporter could not do (the outer ones say which step failed)."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[0][:300] if lines else ''}"


def example_inputs(config: ModelConfig, batch: int) -> tuple[Tensor, Tensor | None, Tensor]:
    """Random inputs of the network's shapes, with a level pinhole camera's P (focal length = the input width)."""
    gen = torch.Generator().manual_seed(0)
    width, height = config.input_size
    rgb = torch.randn(batch, 3, height, width, generator=gen)
    motion = (
        torch.randn(batch, config.motion_channels, height, width, generator=gen) if config.motion_channels else None
    )
    P = torch.tensor([[width, 0.0, width / 2, 0.0], [0.0, width, height / 2, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return rgb, motion, P.expand(batch, 3, 4).contiguous()


def exportable(model: BEVModNet) -> BEVModNet:
    """A float32 copy on the CPU in eval mode, its view transform one the runtimes run well (same weights)."""
    net = copy.deepcopy(model).float().cpu().eval().to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]
    # The same modules, weights and buffers; one method differs.
    if isinstance(net.view_transform, LiftSplat):
        net.view_transform.__class__ = ExportableLiftSplat
    elif isinstance(net.view_transform, ResampleToBEV):
        resample = net.view_transform
        resample.__class__ = ExportableResampleToBEV
        assert isinstance(resample, ExportableResampleToBEV)
        resample.prepare(net.config.input_size)
    return net


class ExportableResampleToBEV(ResampleToBEV):
    """`ResampleToBEV` as two products with constant matrices, which is what adaptive average pooling is.

    The exporter decomposes ``adaptive_avg_pool2d`` to a size that is not a factor of the input into gathers and
    selects, which took most of the network's time in OpenVINO (70 of 110 ms of the paper's network in int8).
    Pooling is separable: the mean over a window of rows and columns is ``A_rows @ map @ A_cols^T``, where row i
    of ``A`` averages input positions floor(i n / m) .. ceil((i + 1) n / m) - 1, torch's windows. The matrices
    are buffers made for the maps of one input size (`prepare`), so the graph holds them as constants.
    """

    def prepare(self, input_size: tuple[int, int]) -> None:
        width, height = input_size
        for k, (stride, (rows, cols)) in enumerate(zip(STRIDES, self.sizes, strict=True)):
            h, w = downsampled((height, width), stride)
            self.register_buffer(f"rows_{k}", pooling_matrix(h, rows), persistent=False)
            self.register_buffer(f"cols_{k}", pooling_matrix(w, cols).T.contiguous(), persistent=False)

    def forward(self, maps: list[Tensor], P: Tensor | None) -> list[Tensor]:
        return [getattr(self, f"rows_{k}") @ m @ getattr(self, f"cols_{k}") for k, m in enumerate(maps)]


def pooling_matrix(size: int, out: int) -> Tensor:
    """(out, size): row i averages the inputs of adaptive average pooling's window i."""
    matrix = torch.zeros(out, size)
    for i in range(out):
        start, end = (i * size) // out, -(-((i + 1) * size) // out)
        matrix[i, start:end] = 1.0 / (end - start)
    return matrix


class ExportableLiftSplat(LiftSplat):
    """`LiftSplat` with one splat path fixed at export, where torch chooses by P's values at every call.

    A level camera (pitch 0) takes the column splat, torch's path for a rectified camera without skew, with a
    guard in the graph: a P whose rays' x or z depend on the row gives NaN logits instead of a wrong BEV (the
    runtimes refuse them). A pitched camera never takes the column path: the general splat, one depth bin at a
    time, which makes a graph of some ten nodes per bin and scale (minutes to export at 32 bins).
    """

    def splat(self, features: Tensor, depth_probs: Tensor, P: Tensor, grid: BEVGrid) -> Tensor:
        batch, _, h, w = features.shape
        with torch.no_grad():
            rays, origin = self.rays_in_road_frame(P.float(), h, w)
        if self.pitch != 0:
            return self.splat_pixels(features, depth_probs, rays, origin, grid)
        rays = rays.view(batch, 3, h, w)
        columns = rays[:, [0, 2]]
        separable = (columns - columns[:, :, :1]).abs().amax(dim=(1, 2, 3)) < 1e-6  # torch's test, per frame
        bev = self.splat_columns(features, depth_probs, rays, origin, grid)
        return torch.where(separable.view(batch, 1, 1, 1), bev, torch.full_like(bev, float("nan")))


def inverse_3x3(M: Tensor) -> Tensor:
    """``aten.linalg_inv`` of (..., 3, 3) matrices as adjugate / determinant, which ONNX can express.

    The adjugate's columns are cross products of the rows.
    """
    if M.shape[-2:] != (3, 3):
        raise NotImplementedError(f"the exporter inverts 3x3 matrices only, not {tuple(M.shape[-2:])}")
    r0, r1, r2 = M[..., 0, :], M[..., 1, :], M[..., 2, :]
    adjugate = torch.stack([torch.linalg.cross(r1, r2), torch.linalg.cross(r2, r0), torch.linalg.cross(r0, r1)], -1)
    return adjugate / (r0 * adjugate[..., 0]).sum(-1)[..., None, None]
