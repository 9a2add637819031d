"""`bevmod train LABELS FLOW --out run/`: train BEV-MODNet on a labels MCAP and its flow cache."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

import bevmod_train
from bevmod_cli.options import CONFIG, DEVICE, FLIP_AVERAGE, LOADER_WORKERS, PRECISION, SETS
from bevmod_cli.ui import RichProgress, out
from bevmod_core.errors import ConfigError
from bevmod_train import PRESETS, RECOMMENDED, VARIANTS, configure, load_run_config, parse_sets, read_config_file


def train(
    labels_mcap: Annotated[Path, typer.Argument(help="The labels MCAP written by `bevmod label`.")],
    flow_cache: Annotated[Path, typer.Argument(help="Its flow cache written by `bevmod flow`.")],
    out_dir: Annotated[Path | None, typer.Option("--out", help="The run folder to write.")] = None,
    config_file: Annotated[Path | None, CONFIG] = None,
    sets: Annotated[list[str] | None, SETS] = None,
    preset_name: Annotated[
        str | None, typer.Option("--preset", help=f"{' or '.join(PRESETS)} (default paper: the paper's settings).")
    ] = None,
    variant: Annotated[
        str | None,
        typer.Option(
            "--variant",
            help=f"Model variant: {', '.join(VARIANTS)} (default {RECOMMENDED}: lift with LiDAR-supervised depth, "
            "RGB + flow; the paper's are flow, rgb_prev and front).",
        ),
    ] = None,
    epochs: Annotated[int | None, typer.Option("--epochs", help="Epochs (default: the preset's).")] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", help="Batch over all processes (default: the preset's).")
    ] = None,
    val_drives: Annotated[
        list[str] | None,
        typer.Option(
            "--val-drives", help="Drive name or glob held out for validation; repeatable (default: the last drive)."
        ),
    ] = None,
    split_file: Annotated[
        Path | None, typer.Option("--split", help='JSON {"train": [...], "val": [...]} of drive names or globs.')
    ] = None,
    classes: Annotated[
        str | None, typer.Option("--classes", help="vehicles (Car, Van, Truck; default) or all labelled classes.")
    ] = None,
    optimizer: Annotated[str | None, typer.Option("--optimizer", help="ranger (default) or adamw.")] = None,
    lr: Annotated[float | None, typer.Option("--lr", help="Learning rate (default: the preset's).")] = None,
    weight_decay: Annotated[float | None, typer.Option("--weight-decay", help="Decoupled weight decay.")] = None,
    depth_weight: Annotated[
        float | None, typer.Option("--depth-weight", help="Weight of the LiDAR depth loss (variant depth).")
    ] = None,
    patience: Annotated[
        int | None, typer.Option("--patience", help="Stop after this many epochs without a better validation IoU.")
    ] = None,
    precision: Annotated[str | None, PRECISION] = None,
    flip_average: Annotated[str | None, FLIP_AVERAGE] = None,
    pretrained: Annotated[
        Path | None, typer.Option("--pretrained", help="A torchvision resnet18 state-dict file (ImageNet weights).")
    ] = None,
    resume: Annotated[
        Path | None, typer.Option("--resume", help="Continue this run folder exactly, with its own configuration.")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed (default 0).")] = None,
    device: Annotated[str | None, DEVICE] = None,
    workers: Annotated[int | None, LOADER_WORKERS] = None,
) -> None:
    """Train a model on the labels and their flow; writes checkpoints, metrics and curves into the run folder.

    The configuration is the preset's, then the --config file's fields, then --set, then the options here; the run
    folder keeps the result as config.toml.

    Several GPUs: torchrun --nproc-per-node N -m bevmod_cli train LABELS FLOW --out run/
    """
    changes = {
        "preset": preset_name,
        "variant": variant,
        "epochs": epochs,
        "batch_size": batch_size,
        "classes": classes,
        "optimizer": optimizer,
        "lr": lr,
        "weight_decay": weight_decay,
        "depth_weight": depth_weight,
        "patience": patience,
        "precision": precision,
        "flip_average": flip_average,
        "seed": seed,
        "val_drives": tuple(val_drives) if val_drives else None,
        "split_file": None if split_file is None else str(split_file),
        "pretrained": None if pretrained is None else str(pretrained),
    }
    speed = {k: v for k, v in {"device": device, "workers": workers}.items() if v is not None}
    options = {k: v for k, v in changes.items() if v is not None}
    if resume is not None:
        given = [f"--{k.replace('_', '-')}" for k in options] + ["--config"] * (config_file is not None)
        given += ["--set"] * bool(sets)
        if given or out_dir not in (None, resume):
            raise ConfigError(f"--resume continues the run's own configuration; drop {', '.join(given) or '--out'}")
        config, run_dir = load_run_config(resume).with_changes(**speed), resume
    elif out_dir is None:
        raise ConfigError("give the run folder with --out (or --resume a run)")
    else:
        file_layer = {} if config_file is None else read_config_file(config_file)
        config, run_dir = configure(file_layer, parse_sets(sets or []), options, speed), out_dir

    main_process = os.environ.get("RANK", "0") == "0"  # under torchrun, rank 0 speaks for the run
    with RichProgress() as bars:
        progress = bars if main_process else None
        result = bevmod_train.train(labels_mcap, flow_cache, run_dir, config, progress, resume=resume is not None)
    if not main_process:
        return
    best, last = result.best, result.last
    line = f"{result.status}: {run_dir} after {result.epochs_done}/{config.epochs} epochs"
    if best is not None and last is not None:
        line += (
            f"; validation moving IoU {_iou(last.moving_iou)} at threshold {last.threshold:g}"
            f"{' flip-averaged' if last.flip_average else ''} (last.pt), best {_iou(best.moving_iou)} at epoch "
            f"{best.epoch} (best.pt); initialised {result.initialisation}"
        )
    out.print(line, highlight=False)
    if result.failed:  # a non-finite loss: the run did not finish its work
        raise typer.Exit(1)


def _iou(value: float | None) -> str:
    return "undefined (no moving cell to find, none found)" if value is None else f"{value:.3f}"
