"""The flow stage: the flow of every labelled frame, computed across processes and cached in HDF5.

Work is split into segments (runs of consecutive frames of one drive). Each
finished segment becomes a part file in ``<out>.parts/``, written under a
temporary name and renamed once closed, so a part is complete or absent
whatever kills the run (kill -9 included). A rerun reads the parts that are
there, computes the rest, and merges everything into ``<out>`` (again a
rename of a closed file) by copying the stored chunks. A part that cannot be
read, or a temporary file left by a kill, is discarded and recomputed.
Fields are deterministic, so a resumed run gives the same cache as an
uninterrupted one.
"""

from __future__ import annotations

import contextlib
import fcntl
import multiprocessing
import multiprocessing.connection
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader, FlowCacheWriter, flow_provenance
from bevmod_core.labels import LabelsReader
from bevmod_core.progress import NullProgress, Progress
from bevmod_flow.backends import FlowBackend, FlowConfig, flow_at_scale

SEGMENT_FRAMES = 16  # frames per part file: what a kill can lose per worker, against a file per few frames


class FrameKey(Protocol):
    @property
    def drive(self) -> str: ...
    @property
    def frame(self) -> int: ...
    @property
    def has_image(self) -> bool: ...


class FrameSource(Protocol):
    """Where the frames come from: `bevmod_core.labels.LabelsReader` is one; tests make others."""

    @property
    def artifact_id(self) -> str: ...
    @property
    def frames(self) -> Sequence[FrameKey]: ...
    def image(self, drive: str, frame: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) of one frame."""

    def __enter__(self) -> FrameSource: ...
    def __exit__(self, *exc: Any) -> Any: ...


SourceOpener = Callable[[], FrameSource]  # picklable: each worker process opens its own source


@dataclass(frozen=True)
class Segment:
    """Consecutive frames of one drive; the first one's predecessor is ``frames[0] - 1``."""

    drive_index: int
    drive: str
    frames: tuple[int, ...]

    @property
    def part_name(self) -> str:
        return f"part-{self.drive_index:04d}-{self.frames[0]:010d}-{self.frames[-1]:010d}.h5"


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
    size_bytes: int

    @property
    def frames_per_second(self) -> float:
        return self.computed / self.seconds if self.computed and self.seconds > 0 else 0.0


def flow_frames(keys: Sequence[FrameKey]) -> dict[str, list[int]]:
    """Per drive, the frames that get flow: those with an image whose predecessor in the drive has one too."""
    with_image = {(key.drive, key.frame) for key in keys if key.has_image}
    by_drive: dict[str, list[int]] = {}
    for drive, frame in sorted(with_image):
        if (drive, frame - 1) in with_image:
            by_drive.setdefault(drive, []).append(frame)
    return by_drive


def plan_segments(todo: dict[str, list[int]], drive_order: Sequence[str], size: int = SEGMENT_FRAMES) -> list[Segment]:
    """Split each drive's frames into runs of consecutive frames of at most ``size``."""
    segments = []
    for drive_index, drive in enumerate(drive_order):
        run: list[int] = []
        for frame in todo.get(drive, []):
            if run and (frame != run[-1] + 1 or len(run) == size):
                segments.append(Segment(drive_index, drive, tuple(run)))
                run = []
            run.append(frame)
        if run:
            segments.append(Segment(drive_index, drive, tuple(run)))
    return segments


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def flow_cache(
    labels_mcap: Path,
    out: Path,
    config: FlowConfig | None = None,
    *,
    workers: int | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> FlowCacheSummary:
    """Compute (or finish) the flow cache ``out`` for every frame of a labels MCAP that has a predecessor."""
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
    progress: Progress | None = None,
    segment_frames: int = SEGMENT_FRAMES,
) -> FlowCacheSummary:
    """`flow_cache` for any frame source; ``source_name`` names it in messages."""
    started = time.perf_counter()
    config = config or FlowConfig()
    progress = progress or NullProgress()
    out = Path(out)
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
    provenance = flow_provenance(backend.name, backend.params, config.scale, labels_artifact_id)
    artifact_id = provenance["artifact_id"]
    total = sum(map(len, expected.values()))
    drive_order = sorted(expected)

    # A finished cache with this identity: nothing to do; with another: refused unless forced.
    parts_dir = out.with_name(out.name + ".parts")
    _check_writable(out)
    if out.exists() and _cache_matches(out, artifact_id, expected, provenance, force):
        shutil.rmtree(parts_dir, ignore_errors=True)  # left if a run was killed between its rename and clean-up
        return _summary(out, expected, 0, total, started, backend, config, 0)
    parts_dir.mkdir(exist_ok=True)
    with _locked(parts_dir, out):
        # Keep the parts already on disk, compute the other frames into new parts, then merge them all.
        parts = _load_parts(parts_dir, artifact_id, force, progress)
        done = {(drive, frame) for frames in parts.values() for drive, frame in frames}
        todo = {drive: [f for f in frames if (drive, f) not in done] for drive, frames in expected.items()}
        segments = plan_segments(todo, drive_order, segment_frames)
        workers = max(1, min(workers or default_workers(), len(segments) or 1))

        progress.start("flow", f"flow ({backend.name} {backend.params['preset']})", total)
        progress.advance("flow", len(done))
        if done:
            progress.log(f"resuming: {len(done)} of {total} frames are in {parts_dir}")
        for segment, fields, image_size in _compute(open_source, config, segments, workers):
            part = parts_dir / segment.part_name
            _write_part(part, provenance, segment, fields, image_size)
            parts[part] = [(segment.drive, frame) for frame in segment.frames]
            progress.advance("flow", len(segment.frames))

        missing = total - sum(map(len, parts.values()))
        if missing:
            raise RuntimeError(f"{missing} frames have no part after computing all of them")  # a bug, not bad input
        merged = parts_dir / "merged.h5.partial"
        _merge(merged, provenance, expected, drive_order, parts, progress)
        os.replace(merged, out)
        shutil.rmtree(parts_dir)
    computed = total - len(done)
    return _summary(out, expected, computed, total, started, backend, config, workers)


def _summary(
    out: Path,
    expected: dict[str, list[int]],
    computed: int,
    total: int,
    started: float,
    backend: FlowBackend,
    config: FlowConfig,
    workers: int,
) -> FlowCacheSummary:
    return FlowCacheSummary(
        out=out,
        drives=len(expected),
        frames=total,
        computed=computed,
        reused=total - computed,
        seconds=time.perf_counter() - started,
        backend=backend.name,
        preset=str(backend.params["preset"]),
        scale=config.scale,
        workers=workers,
        size_bytes=out.stat().st_size,
    )


def _check_writable(out: Path) -> None:
    if out.is_dir():
        raise InputError("output path is a folder", out, hint="give a file name such as flow.h5")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot write the output: {exc.strerror}", out) from None
    if not os.access(out.parent, os.W_OK):
        raise InputError("cannot write the output: its folder is not writable", out)


@contextlib.contextmanager
def _locked(parts_dir: Path, out: Path) -> Iterator[None]:
    """Hold an exclusive lock on the parts folder: two runs on one output would take each other's parts.

    The kernel drops the lock when the process dies, so a killed run never leaves it held.
    """
    with open(parts_dir / "lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError("another `bevmod flow` is writing this output", out) from None
        yield


def _cache_matches(
    out: Path, artifact_id: str, expected: dict[str, list[int]], provenance: dict[str, Any], force: bool
) -> bool:
    """Whether ``out`` already is this cache; a different one is refused unless ``force`` (then it is replaced)."""
    try:
        with FlowCacheReader(out) as cache:
            if cache.artifact_id == artifact_id:
                missing = sum(not cache.has(d, f) for d, frames in expected.items() for f in frames)
                if not missing:
                    return True
                why = f"holds only {sum(map(len, expected.values())) - missing} of its frames"
            else:
                why = _difference(cache.provenance, provenance)
    except InputError as exc:
        why = f"is not a bevmod flow cache ({exc.message})"
        if not force:
            raise InputError(
                f"exists and {why}", out, hint="pass --force to replace it, or choose another --out"
            ) from None
        return False
    if not force:
        raise StaleArtifactError(
            f"existing flow cache {why}", out, hint="pass --force to recompute it, or choose another --out"
        )
    return False


def _difference(cached: dict[str, Any], wanted: dict[str, Any]) -> str:
    """What makes a cache's provenance differ from the one asked for, in words."""
    if cached["inputs"] != wanted["inputs"]:
        return (
            f"was computed from other labels (labels artifact_id {cached['inputs'].get('labels_artifact_id')},"
            f" this MCAP's is {wanted['inputs']['labels_artifact_id']})"
        )
    old, new = cached["config"], wanted["config"]
    changes = [
        f"{key} {old.get(key)} -> {new.get(key)}"
        for key in ("backend", "scale", "layout")
        if old.get(key) != new.get(key)
    ]
    if old.get("backend") == new.get("backend"):
        params_old, params_new = old.get("params", {}), new.get("params", {})
        changes += [
            f"{key} {params_old.get(key)} -> {params_new.get(key)}"
            for key in sorted(set(params_old) | set(params_new))
            if params_old.get(key) != params_new.get(key)
        ]
    return "was computed with other settings (" + ", ".join(changes or ["provenance differs"]) + ")"


def _load_parts(
    parts_dir: Path, artifact_id: str, force: bool, progress: Progress
) -> dict[Path, list[tuple[str, int]]]:
    """The (drive, frame)s of every usable part; leftovers of a kill and unreadable parts are deleted."""
    for leftover in parts_dir.glob("*.partial"):
        leftover.unlink()
    parts: dict[Path, list[tuple[str, int]]] = {}
    for path in sorted(parts_dir.glob("part-*.h5")):
        try:
            with FlowCacheReader(path) as part:
                part_id, frames = part.artifact_id, part.frames()
        except InputError as exc:
            progress.log(f"discarding an unreadable partial file, its frames are recomputed: {exc.one_line()}")
            path.unlink()
            continue
        if not frames:  # readable but holding no finished field: nothing in it counts
            path.unlink()
            continue
        if part_id != artifact_id:
            if not force:
                raise StaleArtifactError(
                    "holds partial work with other settings or from other labels",
                    parts_dir,
                    hint="pass --force to discard it, or delete the folder",
                )
            path.unlink()
            continue
        parts[path] = frames
    return parts


def _write_part(
    part: Path, provenance: dict[str, Any], segment: Segment, fields: list[np.ndarray], image_size: tuple[int, int]
) -> None:
    height, width = fields[0].shape[:2]
    with atomic_path(part) as tmp, FlowCacheWriter(tmp, provenance) as writer:
        writer.add_drive(segment.drive, segment.frames, (width, height), image_size)
        for frame, field in zip(segment.frames, fields, strict=True):
            writer.write(segment.drive, frame, field)
        writer.commit()


def _merge(
    out: Path,
    provenance: dict[str, Any],
    expected: dict[str, list[int]],
    drive_order: Sequence[str],
    parts: dict[Path, list[tuple[str, int]]],
    progress: Progress,
) -> None:
    """Copy every part's fields, as stored, into the new file ``out``."""
    by_drive: dict[str, list[Path]] = {}
    for path, frames in sorted(parts.items(), key=lambda item: item[1][0]):
        by_drive.setdefault(frames[0][0], []).append(path)
    progress.start("merge", "merging the parts", sum(map(len, expected.values())))
    with FlowCacheWriter(out, provenance) as writer:
        for drive in drive_order:
            sizes = None
            for path in by_drive[drive]:
                with FlowCacheReader(path) as part:
                    part_sizes = (part.field_size(drive), part.image_size(drive))
                    if sizes is None:
                        sizes = part_sizes
                        writer.add_drive(drive, expected[drive], *sizes)
                    elif part_sizes != sizes:
                        raise InputError(
                            f"drive {drive}: the frames change size within the drive ({sizes[1]}, {part_sizes[1]})"
                        )
                    for _, frame in part.frames():
                        writer.copy(drive, frame, part)
                    progress.advance("merge", len(parts[path]))
            writer.commit()


class _SegmentWorker:
    """Computes the fields of a segment; one per process, holding its own frame source and backend."""

    def __init__(self, open_source: SourceOpener, config: FlowConfig):
        self._stack = contextlib.ExitStack()
        self.source = self._stack.enter_context(open_source())
        self.backend = config.make_backend()
        self.scale = config.scale

    def __call__(self, segment: Segment) -> tuple[Segment, list[np.ndarray], tuple[int, int]]:
        prev_frame = segment.frames[0] - 1
        prev = self.source.image(segment.drive, prev_frame)
        fields = []
        for frame in segment.frames:
            image = self.source.image(segment.drive, frame)
            if image.shape != prev.shape:
                raise InputError(
                    f"drive {segment.drive}: frame {frame} is {image.shape[1]}x{image.shape[0]} "
                    f"but frame {frame - 1} is {prev.shape[1]}x{prev.shape[0]}"
                )
            fields.append(flow_at_scale(self.backend, prev, image, self.scale).astype(np.float16))
            prev = image
        return segment, fields, (prev.shape[1], prev.shape[0])

    def close(self) -> None:
        self._stack.close()


_worker: _SegmentWorker | None = None


def _start_worker(open_source: SourceOpener, config: FlowConfig) -> None:
    global _worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it ends the pool
    parent = multiprocessing.parent_process()
    if parent is not None:  # a parent killed with -9 cannot end the pool: leave with it instead
        threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True).start()
    cv2.setNumThreads(1)  # parallel across processes, not within one
    _worker = _SegmentWorker(open_source, config)


def _exit_with(parent_sentinel: int) -> None:
    multiprocessing.connection.wait([parent_sentinel])
    os._exit(1)


def _run_segment(segment: Segment) -> tuple[Segment, list[np.ndarray], tuple[int, int]]:
    assert _worker is not None, "the pool initializer did not run"
    return _worker(segment)


def _compute(
    open_source: SourceOpener, config: FlowConfig, segments: list[Segment], workers: int
) -> Iterator[tuple[Segment, list[np.ndarray], tuple[int, int]]]:
    """Fields of each segment, in the order they finish: in this process for one worker, else in a pool."""
    if not segments:
        return
    if workers == 1:
        worker = _SegmentWorker(open_source, config)
        try:
            yield from map(worker, segments)
        finally:
            worker.close()
        return
    # spawn: the parent may hold threads (progress bars, OpenCV), which fork would copy mid-state. An executor,
    # not a Pool: a worker that dies or fails to start breaks it with an error instead of being replaced forever.
    context = multiprocessing.get_context("spawn")
    executor = ProcessPoolExecutor(workers, context, initializer=_start_worker, initargs=(open_source, config))
    try:
        for future in as_completed([executor.submit(_run_segment, segment) for segment in segments]):
            yield future.result()
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
