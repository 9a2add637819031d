"""`bevmod synth OUT`: synthetic drives in the exact KITTI raw layout, with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.ui import RichProgress, out
from bevmod_synth import SynthConfig, generate, parse_size


def synth(
    out_root: Annotated[
        Path, typer.Argument(metavar="OUT", help="KITTI raw root to write <date>/<date>_drive_NNNN_sync/ into.")
    ],
    drives: Annotated[int, typer.Option("--drives", help="Number of drives.")] = 2,
    frames: Annotated[int, typer.Option("--frames", help="Frames per drive (10 Hz).")] = 40,
    seed: Annotated[int, typer.Option("--seed", help="Seed: the same seed writes the same bytes.")] = 0,
    size: Annotated[
        str, typer.Option("--size", help="Image size WIDTHxHEIGHT; the calibration stays 1242x375.")
    ] = "1242x375",
    write_flow: Annotated[
        bool, typer.Option("--write-flow", help="Also write optical-flow ground truth (flow/*.flo).")
    ] = False,
    velodyne: Annotated[bool, typer.Option("--velodyne/--no-velodyne", help="Write Velodyne scans.")] = True,
    annotation_noise: Annotated[
        float, typer.Option("--annotation-noise", help="Scale of KITTI-like tracklet noise; 0 writes the exact truth.")
    ] = 1.0,
    first_drive: Annotated[int, typer.Option("--first-drive", help="Number of the first drive folder.")] = 1,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace drive folders that already exist.")] = False,
) -> None:
    """Write synthetic KITTI raw drives (camera 2, OXTS, Velodyne, tracklets) and a ground_truth.json per drive."""
    config = SynthConfig(
        drives=drives,
        frames=frames,
        seed=seed,
        image_size=parse_size(size),
        write_velodyne=velodyne,
        write_flow=write_flow,
        annotation_noise=annotation_noise,
        first_drive=first_drive,
    )
    with RichProgress() as progress:
        summary = generate(out_root, config, progress, overwrite=overwrite)
    for d in summary.drives:
        tracks = ", ".join(f"{n} {cls}" for cls, n in d.tracklets.items()) or "no tracklets"
        out.print(
            f"{d.path}: {d.frames} frames, {tracks} ({d.moving_tracklets} moving), {d.seconds:.1f} s", highlight=False
        )
    out.print(f"wrote {len(summary.drives)} drives under {summary.root}", highlight=False)
