"""The flow stage's files: the finished cache, the parts of a run in ``<out>.parts/``, and the merge.

Parts go through `bevmod_core.parts.PartsFolder`: written under a temporary
name, their SHA-256 recorded, then renamed; verified against that record
before they are reused, so a damaged part is discarded (and said so) and
recomputed. The merge copies the parts' stored chunks and CRCs into
``merged.h5.partial`` in the parts folder and renames it onto ``<out>``.
"""

from __future__ import annotations

import contextlib
import os
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bevmod_core.atomic import free_bytes, place_error, place_problem
from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.flowcache import FLOW_DTYPE, FlowCacheReader, FlowCacheWriter
from bevmod_core.parts import PartsFolder
from bevmod_core.progress import Progress
from bevmod_flow.compute import Result
from bevmod_flow.plan import PART_NAME

Frames = list[tuple[str, int]]  # the (drive, frame)s a part holds
MERGED = "merged.h5.partial"  # the merge's temporary name, in the parts folder: a killed merge's leftover is cleared
WRITES_AHEAD = 2  # finished segments waiting for the writer thread: bounds memory, keeps the flow running


def cache_matches(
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
    except StaleArtifactError:  # an older layout: its own line says to recompute it with --force
        if not force:
            raise
        return False
    except InputError as exc:
        if not force:
            raise InputError(
                f"exists and is not a bevmod flow cache ({exc.message})",
                out,
                hint="pass --force to replace it, or choose another --out",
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


def load_parts(
    parts: PartsFolder, drive_order: Sequence[str], drives: Iterable[str], artifact_id: str, force: bool
) -> dict[str, Frames]:
    """The frames of every usable part of ``drives``, by part name; damaged or unreadable parts are discarded."""
    wanted = {drive_order.index(drive) for drive in drives}
    found: dict[str, Frames] = {}
    for name in parts.names():
        match = PART_NAME.fullmatch(name)
        if match is None or int(match[1]) not in wanted:
            continue  # another shard's, or not a part
        path = parts.verified(name)  # discards (and logs) a part whose bytes are not those recorded
        if path is None:
            continue
        try:
            with FlowCacheReader(path) as part:
                part_id, frames = part.artifact_id, part.frames()
        except (InputError, StaleArtifactError) as exc:
            parts.discard(name, f"it is not a readable part ({exc.message})")
            continue
        if part_id != artifact_id:
            if not force:
                raise StaleArtifactError(
                    "holds partial work with other settings or from other labels",
                    parts.folder,
                    hint="pass --force to discard it, or delete the folder",
                )
            parts.discard(name, "it was made with other settings or from other labels (--force)")
            continue
        if not frames or any(drive_order[int(match[1])] != drive for drive, _ in frames):
            parts.discard(name, "it does not hold the frames its name says")
            continue
        found[name] = frames
    return found


def field_bytes(result: Result) -> int:
    """Bytes one field of this segment's drive takes in a cache."""
    return int(result[1][0].size) * np.dtype(FLOW_DTYPE).itemsize


def write_parts(
    parts: PartsFolder,
    provenance: dict[str, Any],
    results: Iterable[Result],
    needed_bytes: Callable[[Result], int],
    on_written: Callable[[Result], None],
) -> None:
    """Write each finished segment as a part, in a thread beside the flow (h5py and SHA-256 release the GIL)."""
    writer = ThreadPoolExecutor(1, thread_name_prefix="bevmod-write")
    waiting: deque[tuple[Future[None], Result]] = deque()

    def settle(block: bool) -> None:
        while waiting and (block or waiting[0][0].done() or len(waiting) > WRITES_AHEAD):
            future, result = waiting.popleft()
            future.result()  # raises a write's error here, in the stage's thread
            on_written(result)

    try:
        for result in results:
            waiting.append((writer.submit(_write_part, parts, provenance, result, needed_bytes(result)), result))
            settle(block=False)
        settle(block=True)
    finally:
        writer.shutdown(wait=True, cancel_futures=True)


def _write_part(parts: PartsFolder, provenance: dict[str, Any], result: Result, needed: int) -> None:
    segment, fields, image_size = result
    height, width = fields[0].shape[:2]
    with parts.write(segment.part_name, needed) as tmp, FlowCacheWriter(tmp, provenance) as writer:
        writer.add_drive(segment.drive, segment.frames, (width, height), image_size)
        for frame, field in zip(segment.frames, fields, strict=True):
            writer.write(segment.drive, frame, field)
        writer.commit()


def merge(
    parts: PartsFolder,
    out: Path,
    provenance: dict[str, Any],
    expected: dict[str, list[int]],
    drive_order: Sequence[str],
    found: dict[str, Frames],
    progress: Progress,
) -> None:
    """Copy every part's fields and CRCs, as stored, into a new file renamed onto ``out`` once complete."""
    by_drive: dict[str, list[str]] = {}
    for name, frames in sorted(found.items(), key=lambda item: item[1][0]):
        by_drive.setdefault(frames[0][0], []).append(name)
    merged = parts.path(MERGED)
    needed = sum(os.path.getsize(parts.path(name)) for name in found)  # about the size of the merged file
    progress.start("merge", "merging the parts", sum(map(len, expected.values())))
    try:
        with FlowCacheWriter(merged, provenance) as writer:
            for drive in drive_order:
                sizes = None
                for name in by_drive[drive]:
                    with FlowCacheReader(parts.path(name)) as part:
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
                    progress.advance("merge", len(found[name]))
                writer.commit()
        os.replace(merged, out)
    except OSError as exc:
        reason = place_problem(exc)
        merged.unlink(missing_ok=True)  # first, so that the free space said is what the disk has without it
        if reason is None:
            raise
        raise place_error(out, reason, needed) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            merged.unlink()


def warn_if_short(out: Path, needed: int, log: Callable[[str], None]) -> None:
    """Say early when the disk cannot take what is left to write, rather than only when it fills."""
    free = free_bytes(out)
    if free is not None and free < needed:
        log(
            f"{out}: about {needed / 1e6:.1f} MB still to write (parts, then the merged cache) but {free / 1e6:.1f} MB free"
        )
