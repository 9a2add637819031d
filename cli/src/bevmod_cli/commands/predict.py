"""`bevmod predict CHECKPOINT INPUT --out DIR`: predictions and moving objects for new drives."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.options import DEVICE, DRIVES, FLIP_AVERAGE, PRECISION, flip_average_override
from bevmod_cli.ui import RichProgress, out
from bevmod_pipeline import predict as run_predict


def predict(
    checkpoint: Annotated[Path, typer.Argument(help="A checkpoint (.pt) from `bevmod train`.")],
    source: Annotated[Path, typer.Argument(help="A KITTI raw root or drive folder, or a labels MCAP.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for predictions.mcap and objects.jsonl.")],
    drives: Annotated[list[str] | None, DRIVES] = None,
    threshold: Annotated[
        float | None,
        typer.Option(
            "--threshold", help="On the sigmoids (default: the checkpoint's, chosen on its validation drives)."
        ),
    ] = None,
    device: Annotated[str, DEVICE] = "auto",
    precision: Annotated[str, PRECISION] = "auto",
    runtime: Annotated[
        str,
        typer.Option(
            "--runtime",
            help="auto (the fastest that keeps the decisions: on a CPU in fp32 the fastest runtime installed, timed once "
            "per network and CPU; torch bf16 where bf16 is native, torch on CUDA), "
            "torch, onnxruntime or openvino: the last two run the network exported to ONNX (--onnx, else an export "
            "kept in the export cache).",
        ),
    ] = "auto",
    onnx: Annotated[
        Path | None,
        typer.Option(
            "--onnx", help="An export of this checkpoint (`bevmod export`) for --runtime; checked against it."
        ),
    ] = None,
    flip_average: Annotated[str, FLIP_AVERAGE] = "auto",
    flow_weights: Annotated[
        Path | None, typer.Option("--flow-weights", help="The learned flow's weights, if moved since `bevmod flow`.")
    ] = None,
) -> None:
    """Run a checkpoint causally over drives: BEV predictions (MCAP) and the moving objects per frame (JSON lines)."""
    with RichProgress() as progress:
        summary = run_predict(checkpoint, source, out_dir, drives=drives or "*", threshold=threshold, device=device,
                              precision=precision, runtime=runtime, exported=onnx,
                              flip_average=flip_average_override(flip_average),
                              flow_weights=flow_weights, progress=progress)  # fmt: skip
    out.print(
        f"wrote {out_dir / 'predictions.mcap'} and {out_dir / 'objects.jsonl'}: {summary.frames} frames of "
        f"{summary.drives} drive(s), {summary.objects} moving-object detections, {summary.frames_per_second:.1f} "
        f"frames/s on {summary.device} in {summary.runtime} ({summary.skipped} first frames without a predecessor "
        "skipped)",
        highlight=False,
    )
