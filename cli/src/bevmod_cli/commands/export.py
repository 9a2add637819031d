"""`bevmod export CHECKPOINT --out model.onnx`: the network as ONNX, for ONNX Runtime, OpenVINO or TensorRT."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Annotated

import torch
import typer

from bevmod_cli.ui import err, out
from bevmod_model import load_checkpoint
from bevmod_model.export import export_onnx
from bevmod_model.runtimes import OnnxRuntimeNetwork, probability_difference


def export(
    checkpoint: Annotated[Path, typer.Argument(help="A checkpoint (.pt) from `bevmod train`.")],
    out_file: Annotated[Path, typer.Option("--out", help="The ONNX file to write, e.g. model.onnx.")],
    opset: Annotated[int | None, typer.Option("--opset", help="ONNX opset (default: the exporter's).")] = None,
    check: Annotated[
        bool, typer.Option("--check/--no-check", help="Compare with PyTorch in ONNX Runtime, where it is installed.")
    ] = True,
) -> None:
    """Export a checkpoint's network to ONNX: float32, dynamic batch, logits out.

    Inputs: rgb (batch, 3, H, W), motion (batch, 2 or 3, H, W; absent without motion) and P (batch, 3, 4), the
    calibration as a graph input, not baked in: the ipm and lift view transforms use it, the others ignore it.
    The sigmoid, a front head's IPM and the threshold stay outside (bevmod predict/eval --runtime run them).
    The file's metadata carries the model configuration, a digest of the weights, the training record
    (threshold, provenance) and the export's versions, so a runtime refuses a file of another checkpoint.
    Needs bevmod-model's onnx extra (pip install 'bevmod-model[onnx]').
    """
    loaded = load_checkpoint(checkpoint)
    err.print(f"exporting {checkpoint} (this traces the network; a minute or more for the paper's)", highlight=False)
    metadata = export_onnx(loaded, out_file, source=checkpoint, opset=opset)
    summary = (
        f"wrote {out_file}: inputs {', '.join(metadata.export['inputs'])}, output logits, dynamic batch, "
        f"opset {metadata.export['opset']}, threshold {metadata.record.threshold:g}"
    )
    if check and importlib.util.find_spec("onnxruntime") is not None:
        network = OnnxRuntimeNetwork(out_file, "fp32", torch.device("cpu"))
        summary += f"; ONNX Runtime matches PyTorch to {probability_difference(loaded, network):.1e} in probability"
    out.print(summary, highlight=False)
