"""The options several commands share, declared once: the same flag means the same thing in every command.

A command gives the type and default in its signature, ``device: Annotated[str, DEVICE] = "auto"``, so that a
command that must tell "not given" from a value (``train --resume``) can default to None. (`synth` and `reproduce`
count the drives they make with their own ``--drives``; every other command selects drives with `DRIVES`.)
"""

from __future__ import annotations

import typer

from bevmod_core.errors import ConfigError
from bevmod_model.runtime import DEVICES, PRECISIONS

DEVICE = typer.Option("--device", help=f"{', '.join(DEVICES)}: auto takes CUDA when there is one.")
PRECISION = typer.Option(
    "--precision",
    help=f"{', '.join(PRECISIONS)}: auto computes in bf16 where the hardware does natively (CPUs with AMX or "
    "AVX512-BF16, CUDA GPUs), in fp32 elsewhere; geometry stays float32. eval also takes int8 (--runtime openvino), "
    "flow's raft also fp16 on CUDA.",
)
FLIP_AVERAGE = typer.Option(
    "--flip-average",
    help="auto: training scores each validation pass with and without averaging every frame with its mirror image "
    "and keeps the better, eval and predict run each checkpoint as it chose; on: always average (eval, predict; "
    "twice the network's work); off: never.",
)
FLIP_AVERAGES = ("auto", "on", "off")


def flip_average_override(value: str) -> bool | None:
    """eval's and predict's --flip-average: None keeps each checkpoint's own choice."""
    if value not in FLIP_AVERAGES:
        raise ConfigError(f"--flip-average {value!r} is not one of {', '.join(FLIP_AVERAGES)}")
    return None if value == "auto" else value == "on"


WORKERS = typer.Option("--workers", help="Processes sharing the work (0: one per usable CPU core).")
LOADER_WORKERS = typer.Option("--workers", help="Data-loader processes preparing the samples (0: in this process).")
DRIVES = typer.Option(
    "--drives", help="Drive name or glob on drive folder names, e.g. '*_drive_000?_sync'; repeatable (default: all)."
)
CONFIG = typer.Option(
    "--config",
    help="A TOML file of training configuration fields (\\[model] and \\[model.grid] tables for the network); a run "
    "folder's config.toml repeats that run.",
)
SETS = typer.Option(
    "--set",
    metavar="FIELD=VALUE",
    help="A training configuration field, over --config: --set lr=2e-3 --set model.encoder_width=32; repeatable.",
)
TRAIN_JOBS = typer.Option(
    "--train-jobs",
    help="Training runs side by side on a CPU, the cores shared (0: one per core; runs left over train after them "
    "on more cores each); more samples per minute, but other weights than one run at a time.",
)
