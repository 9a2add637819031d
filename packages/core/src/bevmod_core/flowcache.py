"""The flow cache: optical flow of every labelled frame in one HDF5 file, written by `bevmod flow`.

Training and evaluation read it with `FlowCacheReader`; nothing here computes
flow, so readers need neither OpenCV's flow code nor `bevmod_flow`. The
layout (described for users in ``data_cards/bevmod-flow-cache.md``)::

    /                  attrs: layout, artifact_id, labels_artifact_id, backend,
                              backend_params (JSON), scale, bevmod_version, provenance (JSON)
    /<drive>/flow      float16 (N, H, W, 2), one chunk per row: (u, v) of frame[i],
                       from frame[i] - 1 to frame[i], in pixels of the cached (H, W)
    /<drive>/frame     int32 (N,), ascending: the frame index of each row
    /<drive>/done      bool (N,): the completion record, set only after the row's field is flushed
             attrs:    image_width, image_height (the source frames; H, W = round(scale * size))

A writer commits rows by flushing their fields first and then setting
``done``, so a reader never takes an unflushed field as computed. A file
that another process may still be writing is not opened here: the stage
writes into files under temporary names and renames them when closed.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from bevmod_core import __version__
from bevmod_core.errors import InputError
from bevmod_core.provenance import make_provenance

LAYOUT = "bevmod.flow_cache/1"
FLOW_DTYPE = np.float16
# No filter, chosen with benchmarks/bench_flow.py (table in packages/flow/README.md): on 1242x375
# fields, shuffle+gzip 4 stores 57 % of the bytes but costs 8 ms of CPU per read instead of 1.6 ms
# (and 27 ms per write); shuffle+lzf stores 64 % and reads as slowly. The cache is read every epoch.
CHUNK_FILTERS: dict[str, Any] = {}


def flow_provenance(
    backend: str, backend_params: dict[str, Any], scale: float, labels_artifact_id: str
) -> dict[str, Any]:
    """The provenance block of a flow cache: its ``artifact_id`` changes with anything that changes the fields."""
    config = {"backend": backend, "params": backend_params, "scale": scale, "layout": LAYOUT}
    return make_provenance("flow", config, {"labels_artifact_id": labels_artifact_id})


class FlowCacheWriter:
    """Creates one flow cache file: declare each drive's rows, write fields, `commit` to mark them done."""

    def __init__(self, path: Path, provenance: dict[str, Any]):
        self.path = Path(path)
        self._file = h5py.File(self.path, "w")
        config = provenance["config"]
        attrs = self._file.attrs
        attrs["layout"] = LAYOUT
        attrs["artifact_id"] = provenance["artifact_id"]
        attrs["labels_artifact_id"] = provenance["inputs"]["labels_artifact_id"]
        attrs["backend"] = config["backend"]
        attrs["backend_params"] = json.dumps(config["params"], sort_keys=True)
        attrs["scale"] = float(config["scale"])
        attrs["bevmod_version"] = __version__
        attrs["provenance"] = json.dumps(provenance, sort_keys=True)
        self._rows: dict[str, dict[int, int]] = {}
        self._pending: list[tuple[str, int]] = []

    def add_drive(
        self, drive: str, frames: Sequence[int], field_size: tuple[int, int], image_size: tuple[int, int]
    ) -> None:
        """Declare the rows of ``drive``: ``frames`` ascending, fields of ``field_size`` (W, H) from images of ``image_size``."""
        width, height = field_size
        group = self._file.create_group(drive)
        group.attrs["image_width"], group.attrs["image_height"] = image_size
        group.create_dataset(
            "flow",
            shape=(len(frames), height, width, 2),
            dtype=FLOW_DTYPE,
            chunks=(1, height, width, 2),
            **CHUNK_FILTERS,
        )
        group.create_dataset("frame", data=np.asarray(frames, dtype=np.int32))
        group.create_dataset("done", shape=(len(frames),), dtype=bool, fillvalue=False)
        self._rows[drive] = {int(frame): row for row, frame in enumerate(frames)}

    def write(self, drive: str, frame: int, field: np.ndarray) -> None:
        """Write the (H, W, 2) field of one declared row; it counts as done only after `commit`."""
        row = self._rows[drive][frame]
        self._file[drive]["flow"][row] = field.astype(FLOW_DTYPE, copy=False)
        self._pending.append((drive, row))

    def copy(self, drive: str, frame: int, source: FlowCacheReader) -> None:
        """Copy one field from another cache file of this layout as stored, without decompressing it."""
        filter_mask, chunk = source.raw_chunk(drive, frame)
        row = self._rows[drive][frame]
        self._file[drive]["flow"].id.write_direct_chunk((row, 0, 0, 0), chunk, filter_mask)
        self._pending.append((drive, row))

    def commit(self) -> None:
        """Flush the written fields to the file, then mark their rows done and flush again."""
        self._file.flush()
        for drive, row in self._pending:
            self._file[drive]["done"][row] = True
        self._file.flush()
        self._pending.clear()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> FlowCacheWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FlowCacheReader:
    """Random access to a flow cache by (drive, frame); picklable, so each data-loader worker reopens it."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._open()

    def _open(self) -> None:
        if not self.path.is_file():
            raise InputError(
                "flow cache does not exist", self.path, hint="make it with `bevmod flow LABELS_MCAP --out FILE`"
            )
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise InputError(f"not a readable HDF5 file ({exc})", self.path) from None
        try:
            self._read_index()
        except (KeyError, OSError, ValueError, TypeError) as exc:
            self._file.close()
            raise InputError(f"not a complete bevmod flow cache ({type(exc).__name__}: {exc})", self.path) from None

    def _read_index(self) -> None:
        attrs = self._file.attrs
        if attrs.get("layout") != LAYOUT:
            raise InputError(
                f"not a bevmod flow cache (layout {attrs.get('layout')!r}, expected {LAYOUT!r})", self.path
            )
        self.provenance: dict[str, Any] = json.loads(attrs["provenance"])
        self.artifact_id: str = str(attrs["artifact_id"])
        self.labels_artifact_id: str = str(attrs["labels_artifact_id"])
        self.scale = float(attrs["scale"])
        self.config: dict[str, Any] = self.provenance["config"]
        self._rows: dict[tuple[str, int], int] = {}
        for drive, group in self._file.items():
            frames, done = group["frame"][:], group["done"][:]
            if group["flow"].shape[0] != len(frames) or len(done) != len(frames):
                raise ValueError(f"drive {drive}: flow, frame and done have different lengths")
            self._rows.update({(drive, int(frame)): row for row, frame in enumerate(frames) if done[row]})

    def frames(self) -> list[tuple[str, int]]:
        """Every (drive, frame) whose field is complete, sorted."""
        return sorted(self._rows)

    def drives(self) -> list[str]:
        return sorted({drive for drive, _ in self._rows})

    def has(self, drive: str, frame: int) -> bool:
        return (drive, frame) in self._rows

    def field_size(self, drive: str) -> tuple[int, int]:
        """(W, H) of the cached fields of ``drive``."""
        _, height, width, _ = self._file[drive]["flow"].shape
        return width, height

    def image_size(self, drive: str) -> tuple[int, int]:
        """(W, H) of the frames the flow of ``drive`` was computed from."""
        attrs = self._file[drive].attrs
        return int(attrs["image_width"]), int(attrs["image_height"])

    def flow(self, drive: str, frame: int) -> np.ndarray:
        """Flow from ``frame - 1`` to ``frame``: float32 (H, W, 2), (u, v) in pixels of the cached size."""
        return self._file[drive]["flow"][self._row(drive, frame)].astype(np.float32)

    def raw_chunk(self, drive: str, frame: int) -> tuple[int, bytes]:
        """(filter mask, bytes) of one field as stored, for copying it into another file of this layout."""
        return self._file[drive]["flow"].id.read_direct_chunk((self._row(drive, frame), 0, 0, 0))

    def _row(self, drive: str, frame: int) -> int:
        try:
            return self._rows[(drive, frame)]
        except KeyError:
            raise InputError(
                f"no flow for drive {drive} frame {frame}",
                self.path,
                hint="the first frame of a drive has none; else the cache is from other labels",
            ) from None

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> FlowCacheReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.path = state["path"]
        self._open()
