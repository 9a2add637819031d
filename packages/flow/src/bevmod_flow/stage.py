"""The flow stage: the flow of every labelled frame, computed across processes (or machines) and cached in HDF5.

Work is split into segments (runs of consecutive frames of one drive). Each
finished segment becomes a part file in ``<out>.parts/`` (`bevmod_flow.store`),
complete or absent whatever kills the run. A run without a shard computes
what no part holds yet and merges all parts into ``<out>``; a run with
``shard=Shard(k, n)`` computes the parts of its share of the drives only, so
that shards run side by side (on one machine or many sharing the folder),
and a final run (``merge_only=True`` to refuse computing) merges them. Fields
are deterministic, so every way of splitting the work gives the same cache.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from bevmod_core.atomic import writable_folder
from bevmod_core.errors import ConfigError, InputError
from bevmod_core.flowcache import flow_provenance
from bevmod_core.labels import LabelsReader
from bevmod_core.parts import PartsFolder
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.shards import Shard
from bevmod_core.workers import check_workers
from bevmod_flow import store
from bevmod_flow.backends import FlowConfig
from bevmod_flow.compute import Result, compute
from bevmod_flow.plan import SEGMENT_FRAMES, SourceOpener, flow_frames, plan_segments


@dataclass(frozen=True)
class FlowCacheSummary:
    out: Path
    drives: int
    frames: int
    computed: int
    reused: int
    seconds: float
    backend: str
    preset: str
    scale: float
    workers: int
    size_bytes: int  # of the cache; 0 for a shard, which writes parts only
    shard: Shard | None = None
    merged: bool = False  # whether this run wrote the cache (else it was up to date, or this is a shard)

    @property
    def frames_per_second(self) -> float:
        return self.computed / self.seconds if self.computed and self.seconds > 0 else 0.0


def flow_cache(
    labels_mcap: Path,
    out: Path,
    config: FlowConfig | None = None,
    *,
    workers: int | None = None,
    force: bool = False,
    shard: Shard | None = None,
    merge_only: bool = False,
    progress: Progress | None = None,
) -> FlowCacheSummary:
    """Compute (or finish) the flow cache ``out`` for every frame of a labels MCAP that has a predecessor.

    ``shard``: compute only that share of the drives into ``<out>.parts/``;
    ``merge_only``: make ``out`` from the parts there, refusing to compute missing frames.
    """
    labels_mcap = Path(labels_mcap)
    if not labels_mcap.is_file():
        raise InputError("labels MCAP does not exist", labels_mcap, hint="make it with `bevmod label`")
    return flow_cache_from(
        partial(LabelsReader, labels_mcap),
        out,
        config,
        source_name=str(labels_mcap),
        workers=workers,
        force=force,
        shard=shard,
        merge_only=merge_only,
        progress=progress,
    )


def flow_cache_from(
    open_source: SourceOpener,
    out: Path,
    config: FlowConfig | None = None,
    *,
    source_name: str,
    workers: int | None = None,
    force: bool = False,
    shard: Shard | None = None,
    merge_only: bool = False,
    progress: Progress | None = None,
    segment_frames: int = SEGMENT_FRAMES,
) -> FlowCacheSummary:
    """`flow_cache` for any frame source; ``source_name`` names it in messages."""
    started = time.perf_counter()
    config = config or FlowConfig()
    progress = progress or NullProgress()
    workers = check_workers(workers)  # None: one per usable CPU
    if shard is not None and merge_only:
        raise ConfigError("a shard computes its parts and the merge joins them: give --shard or --merge, not both")
    out = Path(out)
    if out.is_dir():
        raise InputError("output path is a folder", out, hint="give a file name such as flow.h5")
    writable_folder(out.parent)
    # What to compute, and the identity the cache will carry.
    backend = config.make_backend()
    with open_source() as source:
        expected = flow_frames(source.frames)
        has_images = any(key.has_image for key in source.frames)
        labels_artifact_id = source.artifact_id
    if not expected:
        why = "no frame has its predecessor in the same drive" if has_images else "has no camera frames"
        raise InputError(
            f"nothing to compute flow for: {why}",
            source_name,
            hint="flow needs drives of two or more consecutive frames with images",
        )
    weights_file = str(Path(config.weights).resolve()) if config.weights is not None else None
    provenance = flow_provenance(backend.name, backend.params, config.scale, labels_artifact_id, weights_file)
    drive_order = sorted(expected)
    mine = shard.drives({d: len(f) for d, f in expected.items()}) if shard else drive_order
    total = sum(len(expected[d]) for d in mine)
    summary = partial(
        FlowCacheSummary,
        out=out,
        drives=len(mine),
        frames=total,
        backend=backend.name,
        preset=str(backend.params["preset"]),
        scale=config.scale,
        shard=shard,
    )

    # A finished cache with this identity: nothing to do; with another: refused unless forced.
    parts_dir = out.with_name(out.name + ".parts")
    if out.exists() and store.cache_matches(out, provenance["artifact_id"], expected, provenance, force):
        if shard is None:
            shutil.rmtree(parts_dir, ignore_errors=True)  # left if a run was killed between its rename and clean-up
        return summary(computed=0, reused=total, seconds=_since(started), workers=0, size_bytes=out.stat().st_size)
    lock_name = shard.lock_name if shard else "lock"
    with PartsFolder(out, "flow", log=progress.log, lock_name=lock_name) as parts:
        # Keep the parts already on disk, compute the other frames into new parts, then merge them all.
        found = store.load_parts(parts, drive_order, mine, provenance["artifact_id"], force)
        done = {key for frames in found.values() for key in frames}
        todo = {d: [f for f in expected[d] if (d, f) not in done] for d in mine}
        missing = sum(map(len, todo.values()))
        if merge_only and missing:
            short = [d for d in mine if todo[d]]
            raise InputError(
                f"cannot merge: {missing} frames of {len(short)} drive{'s' * (len(short) != 1)} have no part yet"
                f" ({', '.join(short[:3])}{', ...' if len(short) > 3 else ''})",
                out,
                hint="run the shards that hold them (--shard K/N), or leave out --merge to compute them here",
            )
        segments = plan_segments(todo, drive_order, segment_frames)
        workers = max(1, min(workers, len(segments) or 1, getattr(backend, "max_workers", None) or workers))
        what = f"flow ({backend.name} {backend.params['preset']}{f', shard {shard}' if shard else ''})"
        progress.start("flow", what, total)
        progress.advance("flow", len(done))
        if done:
            progress.log(f"resuming: {len(done)} of {total} frames are in {parts.folder}")

        remaining = [missing]
        computing = time.perf_counter()
        status = getattr(progress, "status", None)  # the CLI's bars show a status line

        def needed(result: Result) -> int:  # the parts still to write, then (unsharded) the merged cache
            return store.field_bytes(result) * (remaining[0] + (0 if shard else sum(map(len, expected.values()))))

        def written(result: Result) -> None:
            if remaining[0] == missing:
                store.warn_if_short(out, needed(result), progress.log)
            remaining[0] -= len(result[0].frames)
            found[result[0].part_name] = [(result[0].drive, frame) for frame in result[0].frames]
            progress.advance("flow", len(result[0].frames))
            if status is not None:
                status("flow", f"{(missing - remaining[0]) / (time.perf_counter() - computing):.2f} pairs/s")

        with contextlib.closing(compute(open_source, config, segments, workers)) as results:
            store.write_parts(parts, provenance, results, needed, written)
        if shard is None:
            if remaining[0]:
                raise RuntimeError(f"{remaining[0]} frames have no part after computing all of them")  # a bug
            store.merge(parts, out, provenance, expected, drive_order, found, progress)
            parts.remove()
    size = out.stat().st_size if shard is None else 0
    return summary(
        computed=missing,
        reused=total - missing,
        seconds=_since(started),
        workers=workers,
        size_bytes=size,
        merged=shard is None,
    )


def _since(started: float) -> float:
    return time.perf_counter() - started
