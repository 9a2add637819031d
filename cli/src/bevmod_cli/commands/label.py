"""`bevmod label KITTI_ROOT --out labels.mcap`: moving/static labels, BEV and front-view masks in one MCAP."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.options import DRIVES, WORKERS
from bevmod_cli.ui import RichProgress, out
from bevmod_core.grid import BEVGrid
from bevmod_core.shards import Shard
from bevmod_label import LabelConfig, LabelSummary, label_kitti
from bevmod_label.stats import format_table


def label(
    kitti_root: Annotated[Path, typer.Argument(help="KITTI raw root: <root>/<date>/<date>_drive_<NNNN>_sync/.")],
    out_path: Annotated[Path, typer.Option("--out", help="The labels MCAP to write.")],
    drives: Annotated[list[str] | None, DRIVES] = None,
    overrides: Annotated[
        Path | None, typer.Option("--overrides", help="YAML or JSON file of per-track moving/static overrides.")
    ] = None,
    grid_cell: Annotated[float, typer.Option("--grid-cell", help="BEV cell size (m).")] = 0.25,
    grid_forward: Annotated[float, typer.Option("--grid-forward", help="BEV forward range, 0 to this (m).")] = 50.0,
    grid_lateral: Annotated[float, typer.Option("--grid-lateral", help="BEV lateral half-width, ± this (m).")] = 25.0,
    workers: Annotated[int, WORKERS] = 0,
    skip_invalid: Annotated[
        bool, typer.Option("--skip-invalid", help="Label the valid drives and report the others instead of stopping.")
    ] = False,
    depth: Annotated[
        bool,
        typer.Option(
            "--depth/--no-depth",
            help="Project the Velodyne scans into camera 2 (/camera/depth) where a drive has them.",
        ),
    ] = True,
    shard: Annotated[
        str | None,
        typer.Option(
            "--shard",
            help="K/N: label only shard K of N (drives split by frames, see the label README) into OUT.parts/; "
            "a final run without --shard merges the shards' parts into OUT.",
        ),
    ] = None,
    merge: Annotated[
        bool,
        typer.Option(
            "--merge", help="Only merge the parts the shards left: refuse, naming them, if drives are missing."
        ),
    ] = False,
) -> None:
    """Label KITTI raw drives: moving/static objects, BEV and front-view masks, LiDAR depth, per-frame records, in one MCAP.

    A killed or failed run keeps every finished drive in OUT.parts/; rerun the same command to resume.
    """
    grid = BEVGrid(x_min=-grid_lateral, x_max=grid_lateral, z_min=0.0, z_max=grid_forward, cell=grid_cell)
    with RichProgress() as progress:
        summary = label_kitti(
            kitti_root,
            out_path,
            LabelConfig(grid=grid, depth=depth),
            pattern=drives or "*",
            overrides_path=overrides,
            workers=None if workers == 0 else workers,
            skip_invalid=skip_invalid,
            progress=progress,
            shard=Shard.parse(shard) if shard is not None else None,
            merge_only=merge,
        )
    stats = summary.statistics
    reused = f", {len(summary.reused)} reused from earlier runs" if summary.reused else ""
    if summary.shard is not None:
        out.print(
            f"shard {summary.shard}: {len(summary.drives)} drives, {stats['frames']} frames{reused}, "
            f"{summary.seconds:.1f} s, parts in {summary.parts_folder}; "
            f"run without --shard (or with --merge) once every shard is done",
            highlight=False,
            markup=False,
        )
        _report_depth_and_skips(summary, depth)
        return
    out.print(
        f"wrote {summary.output}: {len(summary.drives)} drives, {stats['frames']} frames "
        f"({stats['frames_with_image']} with images), {stats['labelled_objects']} labelled objects, "
        f"{summary.seconds:.1f} s{reused}, artifact {summary.artifact_id}",
        highlight=False,
    )
    out.print(format_table(stats["per_class"]), highlight=False, markup=False)
    _report_depth_and_skips(summary, depth)
    if summary.overrides_unused:
        numbers = ", ".join(map(str, summary.overrides_unused))
        out.print(f"overrides not used (their drives were not labelled): entries {numbers}", highlight=False)


def _report_depth_and_skips(summary: LabelSummary, depth: bool) -> None:
    with_depth = sum(d.depth_frames for d in summary.drives)
    if depth and with_depth:
        out.print(f"LiDAR depth (/camera/depth) for {with_depth} frames", highlight=False)
    if depth and summary.without_depth:
        out.print(
            f"no Velodyne scans, labelled without depth: {', '.join(summary.without_depth)}",
            highlight=False,
            markup=False,
        )
    for line in summary.skipped:
        out.print(f"skipped {line}", highlight=False, markup=False)
