"""`bevmod label KITTI_ROOT --out labels.mcap`: moving/static labels, BEV and front-view masks in one MCAP."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.ui import RichProgress, out
from bevmod_core.grid import BEVGrid
from bevmod_label import LabelConfig, label_kitti
from bevmod_label.stats import format_table


def label(
    kitti_root: Annotated[Path, typer.Argument(help="KITTI raw root: <root>/<date>/<date>_drive_<NNNN>_sync/.")],
    out_path: Annotated[Path, typer.Option("--out", help="The labels MCAP to write.")],
    drives: Annotated[
        str, typer.Option("--drives", help="Glob on drive folder names, e.g. '*_drive_000?_sync'.")
    ] = "*",
    overrides: Annotated[
        Path | None, typer.Option("--overrides", help="YAML or JSON file of per-track moving/static overrides.")
    ] = None,
    grid_cell: Annotated[float, typer.Option("--grid-cell", help="BEV cell size (m).")] = 0.25,
    grid_forward: Annotated[float, typer.Option("--grid-forward", help="BEV forward range, 0 to this (m).")] = 50.0,
    grid_lateral: Annotated[float, typer.Option("--grid-lateral", help="BEV lateral half-width, ± this (m).")] = 25.0,
    workers: Annotated[int, typer.Option("--workers", help="Drives labelled in parallel (default: CPU count).")] = 0,
    skip_invalid: Annotated[
        bool, typer.Option("--skip-invalid", help="Label the valid drives and report the others instead of stopping.")
    ] = False,
) -> None:
    """Label KITTI raw drives: moving/static objects, BEV and front-view masks, per-frame records, in one MCAP."""
    grid = BEVGrid(x_min=-grid_lateral, x_max=grid_lateral, z_min=0.0, z_max=grid_forward, cell=grid_cell)
    with RichProgress() as progress:
        summary = label_kitti(
            kitti_root,
            out_path,
            LabelConfig(grid=grid),
            pattern=drives,
            overrides_path=overrides,
            workers=workers or os.cpu_count() or 1,
            skip_invalid=skip_invalid,
            progress=progress,
        )
    stats = summary.statistics
    out.print(
        f"wrote {summary.output}: {len(summary.drives)} drives, {stats['frames']} frames "
        f"({stats['frames_with_image']} with images), {stats['labelled_objects']} labelled objects, "
        f"{summary.seconds:.1f} s, artifact {summary.artifact_id}",
        highlight=False,
    )
    out.print(format_table(stats["per_class"]), highlight=False, markup=False)
    for line in summary.skipped:
        out.print(f"skipped {line}", highlight=False, markup=False)
    if summary.overrides_unused:
        numbers = ", ".join(map(str, summary.overrides_unused))
        out.print(f"overrides not used (their drives were not labelled): entries {numbers}", highlight=False)
