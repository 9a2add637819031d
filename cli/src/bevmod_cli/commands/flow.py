"""`bevmod flow LABELS_MCAP --out flow.h5`: optical flow of every labelled frame, cached in HDF5."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bevmod_cli.options import DEVICE, PRECISION, WORKERS
from bevmod_cli.ui import RichProgress, out
from bevmod_core.shards import Shard
from bevmod_flow import BACKENDS, DEFAULT_BACKEND, FlowConfig, flow_cache


def flow(
    labels_mcap: Annotated[Path, typer.Argument(help="The labels MCAP written by `bevmod label`.")],
    out_path: Annotated[Path, typer.Option("--out", help="The flow cache (HDF5) to write or finish.")],
    backend: Annotated[str, typer.Option("--backend", help=f"Flow method: {', '.join(BACKENDS)}.")] = DEFAULT_BACKEND,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            help="The backend's preset (default: its own): "
            + "; ".join(f"{name}: {', '.join(e.presets)} (default {e.default_preset})" for name, e in BACKENDS.items())
            + ".",
        ),
    ] = None,
    scale: Annotated[
        float, typer.Option("--scale", help="Compute at this fraction of the image size; u, v are in its pixels.")
    ] = 1.0,
    workers: Annotated[int, WORKERS] = 0,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a cache made with other settings or from other labels.")
    ] = False,
    shard: Annotated[
        str | None,
        typer.Option(
            "--shard",
            help="K/N: compute only shard K of N (a share of the drives, balanced by frames) into OUT.parts/, "
            "beside the other shards; then make OUT with --merge.",
        ),
    ] = None,
    merge: Annotated[
        bool, typer.Option("--merge", help="Make OUT from the shards' parts; refuse if a frame has none.")
    ] = False,
    weights: Annotated[
        Path | None,
        typer.Option("--weights", help="raft: the weights file (the authors' raft-*.pth or torchvision's state dict)."),
    ] = None,
    device: Annotated[str, DEVICE] = "auto",
    precision: Annotated[str | None, PRECISION] = None,
    iterations: Annotated[int | None, typer.Option("--iterations", help="raft: refinement steps (default 12).")] = None,
    batch: Annotated[
        int | None, typer.Option("--batch", help="raft: frame pairs per pass, memory-capped (default 1; CUDA 4).")
    ] = None,
) -> None:
    """Compute the flow from frame t-1 to t of every labelled frame and cache it; a rerun finishes or skips the work."""
    params = {k: v for k, v in (("precision", precision), ("iterations", iterations)) if v is not None}
    config = FlowConfig(backend=backend, preset=preset, params=params, scale=scale,
                        weights=None if weights is None else str(weights), device=device, batch=batch)  # fmt: skip
    part = Shard.parse(shard) if shard is not None else None
    with RichProgress() as progress:
        summary = flow_cache(
            labels_mcap,
            out_path,
            config,
            workers=workers or None,
            force=force,
            shard=part,
            merge_only=merge,
            progress=progress,
        )
    if summary.merged:
        reused = f", {summary.reused} from earlier runs or shards" if summary.reused else ""
        out.print(
            f"wrote {summary.out}: {summary.frames} frames of {_drives(summary.drives)} ({summary.computed} computed"
            f"{reused}), {summary.backend} {summary.preset} at scale {summary.scale:g}, "
            f"{summary.size_bytes / 2**20:.1f} MiB, {summary.seconds:.1f} s"
            + (f", {summary.frames_per_second:.1f} frames/s on {summary.workers} workers" if summary.computed else ""),
            highlight=False,
        )
    elif summary.shard is not None and not summary.size_bytes:
        parts = out_path.with_name(out_path.name + ".parts")
        out.print(
            f"shard {summary.shard}: {summary.frames} frames of {_drives(summary.drives)} in {parts} "
            f"({summary.computed} computed, {summary.reused} there already), {summary.seconds:.1f} s"
            + (f", {summary.frames_per_second:.1f} frames/s on {summary.workers} workers" if summary.computed else "")
            + f"; when every shard is done: bevmod flow {labels_mcap} --out {out_path} --merge",
            highlight=False,
        )
    else:
        out.print(f"{summary.out} is up to date: {summary.frames} frames of {_drives(summary.drives)}", highlight=False)


def _drives(count: int) -> str:
    return f"{count} drive" if count == 1 else f"{count} drives"
