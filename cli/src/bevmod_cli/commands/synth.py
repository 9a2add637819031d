"""`bevmod synth OUT`: synthetic drives in the exact KITTI raw layout, with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.options import WORKERS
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
    velodyne_fov: Annotated[
        float,
        typer.Option(
            "--velodyne-fov", help="Degrees of the Velodyne's turn recorded, centred ahead (360: a full turn)."
        ),
    ] = 360.0,
    annotation_noise: Annotated[
        float, typer.Option("--annotation-noise", help="Scale of KITTI-like tracklet noise; 0 writes the exact truth.")
    ] = 1.0,
    first_drive: Annotated[int, typer.Option("--first-drive", help="Number of the first drive folder.")] = 1,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Write every drive anew, even those made with another configuration.")
    ] = False,
    workers: Annotated[int, WORKERS] = 0,
) -> None:
    """Write synthetic KITTI raw drives (camera 2, OXTS, Velodyne, tracklets) and a ground_truth.json per drive.

    A rerun into the same OUT finishes an interrupted run: drives already written with the same options are kept.
    """
    config = SynthConfig(
        drives=drives,
        frames=frames,
        seed=seed,
        image_size=parse_size(size),
        write_velodyne=velodyne,
        velodyne_fov=velodyne_fov,
        write_flow=write_flow,
        annotation_noise=annotation_noise,
        first_drive=first_drive,
    )
    with RichProgress() as progress:
        summary = generate(out_root, config, progress, overwrite=overwrite, workers=workers)
    for d in summary.drives:
        tracks = ", ".join(f"{n} {cls}" for cls, n in d.tracklets.items()) or "no tracklets"
        took = "kept (written before with these options)" if d.kept else f"{d.seconds:.1f} s"
        out.print(f"{d.path}: {d.frames} frames, {tracks} ({d.moving_tracklets} moving), {took}", highlight=False)
    kept = f", kept {len(summary.kept)} written before" if summary.kept else ""
    processes = f"{summary.workers} worker process" + ("es" if summary.workers > 1 else "")
    out.print(f"wrote {len(summary.written)} drives under {summary.root}{kept} ({processes})", highlight=False)
