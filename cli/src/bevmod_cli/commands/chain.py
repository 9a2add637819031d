"""`bevmod demo` and `bevmod reproduce`: the whole chain on synthetic drives, in one command."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from bevmod_cli.options import CONFIG, DEVICE, SETS, TRAIN_JOBS
from bevmod_cli.ui import RichProgress, out
from bevmod_model.runtime import choose_device, resolve_precision
from bevmod_pipeline import DEMO, REPRODUCTION, ChainConfig, run_chain
from bevmod_synth import parse_size
from bevmod_train import parse_sets, read_config_file
from bevmod_train.settings import merged


def demo(
    out_dir: Annotated[
        Path, typer.Argument(help="Folder for every artifact (new, or a demo folder to continue).")
    ] = Path("demo"),
    device: Annotated[str, DEVICE] = "auto",
    train_jobs: Annotated[int, TRAIN_JOBS] = DEMO.train_jobs,
    config_file: Annotated[Path | None, CONFIG] = None,
    sets: Annotated[list[str] | None, SETS] = None,
) -> None:
    """Synthetic drives -> labels -> flow -> train (end-to-end BEV and front view + IPM) -> eval; print the comparison.

    --config and --set change every run's training configuration (not its preset, variant or split).
    """
    settings = _train_settings(config_file, sets)
    _run(out_dir, dataclasses.replace(DEMO, device=device, train_jobs=train_jobs, train_settings=settings), "demo")


def reproduce(
    out_dir: Annotated[Path, typer.Argument(help="Folder for the study (new, or one to continue).")] = Path(
        "reproduction"
    ),
    drives: Annotated[
        int, typer.Option("--drives", help="Synthetic drives to train and validate on.")
    ] = REPRODUCTION.drives,
    val_drives: Annotated[
        int, typer.Option("--val-drives", help="The last this many of them validate (best epoch, threshold).")
    ] = REPRODUCTION.val_drives,
    test_drives: Annotated[
        int, typer.Option("--test-drives", help="Drives of another seed, scored for the tables.")
    ] = REPRODUCTION.test_drives,
    frames: Annotated[int, typer.Option("--frames", help="Frames per drive (10 Hz).")] = REPRODUCTION.frames,
    size: Annotated[str, typer.Option("--size", help="Image size WIDTHxHEIGHT (KITTI: 1242x375).")] = "x".join(
        map(str, REPRODUCTION.image_size)
    ),
    preset: Annotated[
        str, typer.Option("--preset", help="Training preset: tiny (CPU) or paper (the paper's, a GPU).")
    ] = REPRODUCTION.preset,
    epochs: Annotated[
        int | None,
        typer.Option(
            "--epochs", help=f"Epochs per run (default: {REPRODUCTION.epochs} for tiny, the preset's otherwise)."
        ),
    ] = None,
    device: Annotated[str, DEVICE] = "auto",
    train_jobs: Annotated[int, TRAIN_JOBS] = REPRODUCTION.train_jobs,
    config_file: Annotated[Path | None, CONFIG] = None,
    sets: Annotated[list[str] | None, SETS] = None,
) -> None:
    """The paper's comparisons (Table 2, Table 3) on a synthetic benchmark with held-out drives.

    Trains the recommended model (lift-splat with LiDAR-supervised depth), the
    same network without the depth loss, and the paper's three: RGB+flow and
    RGB+RGB(prev) end-to-end BEV, RGB+flow front view + IPM; then scores all on
    the same held-out frames. Scale it to the paper's settings on a GPU
    with --preset paper --size 1242x375 and more drives. --config and --set change
    every run's training configuration (not its preset, variant or split).
    """
    config = dataclasses.replace(
        REPRODUCTION,
        drives=drives,
        val_drives=val_drives,
        test_drives=test_drives,
        frames=frames,
        image_size=parse_size(size),
        preset=preset,
        epochs=epochs if epochs is not None else (REPRODUCTION.epochs if preset == "tiny" else None),
        device=device,
        train_jobs=train_jobs,
        train_settings=_train_settings(config_file, sets),
    )
    _run(out_dir, config, "reproduce")


def _train_settings(config_file: Path | None, sets: list[str] | None) -> dict:
    """The --config file and --set overrides as one layer over each run's preset."""
    return merged({} if config_file is None else read_config_file(config_file), parse_sets(sets or []))


def fp32_note(device: str) -> str | None:
    """Where training falls back to fp32 on a CPU its minutes about double: say so before they pass."""
    resolved = choose_device(device)
    if resolved.type != "cpu" or resolve_precision("auto", resolved) != "fp32":
        return None
    return (
        "note: this CPU computes bf16 neither with AMX nor with AVX512-BF16, so the models train in fp32: expect "
        "about twice the minutes of a CPU with AMX (docs/speed.md)"
    )


def _run(out_dir: Path, config: ChainConfig, what: str) -> None:
    started = time.perf_counter()
    if (note := fp32_note(config.device)) is not None:
        out.print(note, highlight=False, markup=False)
    with RichProgress() as progress:
        result = run_chain(out_dir, config, progress)
    minutes = (time.perf_counter() - started) / 60
    for step in result.steps:
        out.print(step, highlight=False, markup=False)
    table = Table(
        title=f"{what}: {result.report.meta.frames.evaluated} frames of {len(config.test)} test drives of a seed no "
        f"run saw ({minutes:.1f} min)"
    )
    for column in (
        "run",
        "variant",
        "mIoU (moving, static)",
        "moving IoU",
        "moving AP",
        "static IoU",
        "fps (model, b=1)",
        "fps (pipeline)",
    ):
        table.add_column(column)
    for row in result.report.comparison:
        fps_model = row.fps_model.get("1")
        table.add_row(
            row.name,
            row.variant,
            _pct(row.mean_iou_moving_static),
            _pct(row.moving_iou),
            _pct(row.moving_ap),
            _pct(row.static_iou),
            "n/a" if fps_model is None else f"{fps_model:.1f}",
            "n/a" if row.fps_pipeline is None else f"{row.fps_pipeline:.1f}",
        )
    out.print(table)
    out.print(f"every artifact is in {out_dir}; {out_dir / 'INDEX.md'} says what each file is and how to open it")


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"
