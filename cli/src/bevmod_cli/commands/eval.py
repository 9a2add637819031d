"""`bevmod eval CHECKPOINT... --labels labels.mcap --flow flow.h5 --out report/`: the paper's metrics as a report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.options import DEVICE, DRIVES, FLIP_AVERAGE, LOADER_WORKERS, PRECISION, flip_average_override
from bevmod_cli.ui import RichProgress, out
from bevmod_eval import EvalConfig, evaluate


def eval_checkpoints(
    checkpoints: Annotated[
        list[Path], typer.Argument(help="Checkpoints (.pt) to compare on the same frames, e.g. run/best.pt.")
    ],
    labels: Annotated[Path, typer.Option("--labels", help="The labels MCAP (`bevmod label`).")],
    flow: Annotated[Path, typer.Option("--flow", help="Its flow cache (`bevmod flow`).")],
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for report.md, report.json, figures, predictions.")],
    drives: Annotated[list[str] | None, DRIVES] = None,
    device: Annotated[str, DEVICE] = "auto",
    precision: Annotated[str, PRECISION] = EvalConfig.precision,
    runtime: Annotated[
        str,
        typer.Option(
            "--runtime",
            help="auto (the fastest that keeps the decisions: on a CPU in fp32 the fastest runtime installed at "
            "--batch-size, timed once per network and CPU; torch bf16 where bf16 is native, torch on CUDA; "
            "the report says which ran and why), torch, onnxruntime or openvino for the scored and timed network "
            "(the last two run each checkpoint exported to ONNX, kept in the export cache).",
        ),
    ] = EvalConfig.runtime,
    threshold: Annotated[
        float | None,
        typer.Option("--threshold", help="Decision threshold for every checkpoint (default: each one's own)."),
    ] = None,
    flip_average: Annotated[str, FLIP_AVERAGE] = "auto",
    calibration_frames: Annotated[
        int, typer.Option("--calibration-frames", help="Training-drive frames that --precision int8 calibrates on.")
    ] = EvalConfig.calibration_frames,
    batch_size: Annotated[int, typer.Option("--batch-size", help="Frames per forward pass while scoring.")] = 8,
    workers: Annotated[int, LOADER_WORKERS] = 0,
    classes: Annotated[
        str, typer.Option("--classes", help="Ground-truth classes scored: vehicles (the paper's) or all.")
    ] = "vehicles",
    speed_iterations: Annotated[
        int, typer.Option("--speed-iterations", help="Timed runs per batch size for the model's fps.")
    ] = 10,
    no_predictions: Annotated[bool, typer.Option("--no-predictions", help="Do not write predictions.mcap.")] = False,
    flow_weights: Annotated[
        Path | None, typer.Option("--flow-weights", help="The learned flow's weights, if moved since `bevmod flow`.")
    ] = None,
) -> None:
    """Score checkpoints on a labels MCAP: IoUs, per range and class, PR curves, IPM baseline, fps; write a report.

    --drives defaults to the checkpoints' validation drives.
    """
    config = EvalConfig(
        drives=tuple(drives) if drives else None,
        device=device,
        precision=precision,
        runtime=runtime,
        calibration_frames=calibration_frames,
        threshold=threshold,
        flip_average=flip_average_override(flip_average),
        batch_size=batch_size,
        workers=workers,
        classes=classes,
        speed_iterations=speed_iterations,
        predictions=not no_predictions,
        flow_weights=None if flow_weights is None else str(flow_weights),
    )
    with RichProgress() as progress:
        report = evaluate(checkpoints, labels, flow, out_dir, config, progress)
    frames = report.meta.frames
    out.print(
        f"wrote {out_dir / 'report.md'}: {frames.evaluated} frames of {', '.join(frames.drives)} "
        f"on {report.meta.device['name']}",
        highlight=False,
    )
    for row in report.comparison:
        speed = report.checkpoints[row.name].speed
        pipeline = "n/a" if row.fps_pipeline is None else f"{row.fps_pipeline:.1f}"
        out.print(
            f"  {row.name} ({row.variant}): mIoU {_pct(row.mean_iou_moving_static)}, moving IoU {_pct(row.moving_iou)}"
            f", moving AP {_pct(row.moving_ap)} at threshold {row.threshold:g} (moving IoU at 0.5: "
            f"{_pct(row.moving_iou_at_half)}), pipeline {pipeline} fps in {speed.runtime} {speed.precision} "
            f"({speed.runtime_why})",
            highlight=False,
            markup=False,
        )


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"
