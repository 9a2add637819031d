"""The flow cache: optical flow of every labelled frame in one HDF5 file, written by `bevmod flow`.

Training and evaluation read it with `FlowCacheReader`; nothing here computes
flow, so readers need neither OpenCV's flow code nor `bevmod_flow`. The
layout (described for users in ``data_cards/bevmod-flow-cache.md``)::

    /                  attrs: layout, artifact_id, labels_artifact_id, backend,
                              backend_params (JSON), scale, bevmod_version, provenance (JSON)
    /<drive>/flow      float16 (N, H, W, 2), one unfiltered chunk per row: (u, v) of frame[i],
                       from frame[i] - 1 to frame[i], in pixels of the cached (H, W)
    /<drive>/frame     int32 (N,), ascending: the frame index of each row
    /<drive>/crc32     uint32 (N,): zlib CRC-32 of row i's stored bytes, recorded when it was written
    /<drive>/done      bool (N,): the completion record, set only after the row's field is flushed
             attrs:    image_width, image_height (the source frames; H, W = round(scale * size))
    / attr index_crc32 CRC-32 of everything but the fields (`index_checksum`), recorded when the file is closed

A writer commits rows by flushing their fields first and then setting
``crc32`` and ``done``, so a reader never takes an unflushed field as
computed. The reader checks the index (attributes, frames, CRCs, completion
records) against ``index_crc32`` when it opens the file and every field
against its CRC when it reads it, and refuses non-finite values; the HDF5
1.10 format checksums HDF5's own metadata. So a damaged cache is never read
silently. A file that another process may still be writing is not opened
here: the stage writes into files under temporary names and renames them
when closed.
"""

from __future__ import annotations

import contextlib
import json
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from bevmod_core import __version__
from bevmod_core.errors import BevmodError, DamagedArtifactError, InputError, StaleArtifactError
from bevmod_core.provenance import make_provenance

LAYOUT = "bevmod.flow_cache/2"
OLD_LAYOUTS = {"bevmod.flow_cache/1": "without per-field checksums"}
FLOW_DTYPE = np.float16
# No filter, chosen with benchmarks/bench_flow.py (table in docs/flow.md): on 1242x375
# fields, shuffle+gzip 4 stores 57 % of the bytes but costs 8 ms of CPU per read instead of 1.6 ms
# (and 27 ms per write); shuffle+lzf stores 64 % and reads as slowly. The cache is read every epoch.
# Unfiltered chunks are also what the CRC covers and what the reader reads directly.
CHUNK_FILTERS: dict[str, Any] = {}
RECOMPUTE = "recompute it with `bevmod flow LABELS_MCAP --out FILE --force`"
INDEX_CHECKSUM = "index_crc32"


def index_checksum(file: h5py.File) -> int:
    """CRC-32 of what a reader takes from a cache besides the fields: every attribute (but this checksum), each
    drive's rows, CRCs and completion records, and its flow dataset's shape, type and chunks."""
    crc = 0

    def add(*values: Any) -> None:
        nonlocal crc
        for value in values:
            data = value.encode() if isinstance(value, str) else np.asarray(value).tobytes()
            crc = zlib.crc32(data, zlib.crc32(str(len(data)).encode(), crc))

    for owner in (file, *(file[name] for name in sorted(file))):
        add(owner.name)
        for key in sorted(owner.attrs):
            if key != INDEX_CHECKSUM:
                add(key, owner.attrs[key])
        if isinstance(owner, h5py.Group) and owner.name != "/":
            flow = owner["flow"]
            add(str(flow.shape), flow.dtype.str, str(flow.chunks), owner["frame"][:], owner["crc32"][:])
            add(owner["done"][:])
    return crc


def flow_provenance(
    backend: str,
    backend_params: dict[str, Any],
    scale: float,
    labels_artifact_id: str,
    weights_file: str | None = None,
) -> dict[str, Any]:
    """The provenance block of a flow cache: its ``artifact_id`` changes with anything that changes the fields.

    ``weights_file``: where a learned backend's weights were, recorded in ``config`` for eval and predict to find
    them but left out of the ``artifact_id`` (the weights' SHA-256 is among ``backend_params``), so the file may move.
    """
    config = {"backend": backend, "params": backend_params, "scale": scale, "layout": LAYOUT}
    provenance = make_provenance("flow", config, {"labels_artifact_id": labels_artifact_id})
    if weights_file is not None:
        provenance["config"] = {**config, "weights_file": weights_file}
    return provenance


def to_float16(field: np.ndarray) -> np.ndarray:
    """``field`` as float16, bit for bit numpy's ``astype`` (round to nearest even), in a fifth of its time.

    OpenCV converts with the CPU's F16C instructions; subtracting zero keeps every value (-0 - 0 is -0).
    """
    if field.dtype == FLOW_DTYPE:
        return field
    field = np.ascontiguousarray(field, dtype=np.float32)
    return cv2.subtract(field, np.zeros_like(field), dtype=cv2.CV_16F).reshape(field.shape)


def to_float32(half: np.ndarray) -> np.ndarray:
    """A float16 field as float32 (exact), five times faster than numpy's ``astype``."""
    return cv2.multiply(half, 1.0, dtype=cv2.CV_32F).reshape(half.shape)


def all_finite(half: np.ndarray) -> bool:
    """Whether a float16 array holds no NaN or infinity (those have every exponent bit set)."""
    return not np.any(half.view(np.uint16) & 0x7C00 == 0x7C00)


def _one_line(exc: BaseException) -> str:
    """An exception as one line: HDF5's messages can span lines."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


class _DiskSink:
    """The file object under an HDF5 file being written (h5py's ``fileobj`` driver).

    HDF5 left with a failed write (a full disk) keeps dirty state that fails
    again at every close and can crash the interpreter at exit. So the first
    write error is kept here and later writes are dropped: HDF5 always sees
    success and closes cleanly, and the writer raises the kept error itself.
    """

    def __init__(self, path: Path):
        self._file = open(path, "w+b", buffering=0)  # noqa: SIM115  # closed by FlowCacheWriter.close
        self.error: OSError | None = None  # the first failed write: later ones are dropped

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        size = len(view)
        try:
            while view and self.error is None:
                view = view[self._file.write(view) or 0 :]  # a raw write may take only part of it
        except OSError as exc:
            self.error = exc
        return size

    def truncate(self, size: int | None = None) -> int:
        if self.error is None:
            try:
                return self._file.truncate(size)
            except OSError as exc:
                self.error = exc
        return size or 0

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._file.seek(offset, whence)

    def tell(self) -> int:
        return self._file.tell()

    def readinto(self, buffer: Any) -> int | None:
        return self._file.readinto(buffer)

    def read(self, size: int = -1) -> bytes | None:
        return self._file.read(size)

    def flush(self) -> None:
        pass  # unbuffered

    def close(self) -> None:
        self._file.close()


class FlowCacheWriter:
    """Creates one flow cache file: declare each drive's rows, write fields, `commit` to mark them done.

    A full disk (or any failed write) is raised as the `OSError` it was, from
    the call that met it or from `close`, with the file closed cleanly.
    """

    def __init__(self, path: Path, provenance: dict[str, Any]):
        self.path = Path(path)
        self._sink = _DiskSink(self.path)
        self._reported = False
        try:
            # HDF5 1.10's format checksums its metadata (superblock, object headers, chunk indexes): damage there
            # is an error on open, where the 1.8 format left HDF5 to read garbage and, at times, crash.
            self._file = h5py.File(self._sink, "w", libver=("v110", "v110"))
        except BaseException:
            self._sink.close()
            raise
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
        self._crc: dict[str, np.ndarray] = {}
        self._pending: list[tuple[str, int]] = []
        self._check()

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
        group.create_dataset("crc32", shape=(len(frames),), dtype=np.uint32, fillvalue=0)
        group.create_dataset("done", shape=(len(frames),), dtype=bool, fillvalue=False)
        self._rows[drive] = {int(frame): row for row, frame in enumerate(frames)}
        self._crc[drive] = np.zeros(len(frames), np.uint32)
        self._check()

    def write(self, drive: str, frame: int, field: np.ndarray) -> None:
        """Write the (H, W, 2) field of one declared row; it counts as done only after `commit`."""
        row = self._rows[drive][frame]
        half = np.ascontiguousarray(to_float16(field))
        if not all_finite(half):
            raise ValueError(f"drive {drive} frame {frame}: the flow field holds NaN or infinity")  # a backend's bug
        self._file[drive]["flow"].id.write_direct_chunk((row, 0, 0, 0), half.tobytes(), 0)
        self._crc[drive][row] = zlib.crc32(half.data)
        self._pending.append((drive, row))
        self._check()

    def copy(self, drive: str, frame: int, source: FlowCacheReader) -> None:
        """Copy one field and its CRC from another cache file of this layout as stored.

        The bytes are not checked against the CRC here: parts are verified whole (SHA-256) before they are merged.
        """
        filter_mask, chunk = source.raw_chunk(drive, frame)
        row = self._rows[drive][frame]
        self._file[drive]["flow"].id.write_direct_chunk((row, 0, 0, 0), chunk, filter_mask)
        self._crc[drive][row] = source.checksum(drive, frame)
        self._pending.append((drive, row))
        self._check()

    def commit(self) -> None:
        """Flush the written fields to the file, then record their CRCs and mark their rows done, and flush again."""
        self._file.flush()
        self._check()
        for drive in {drive for drive, _ in self._pending}:
            group = self._file[drive]
            done = group["done"][:]
            done[[row for d, row in self._pending if d == drive]] = True
            group["crc32"][:] = self._crc[drive]
            group["done"][:] = done
        self._file.flush()
        self._pending.clear()
        self._check()

    def close(self) -> None:
        """Record the index checksum and close the file; a write that failed (even one HDF5 made while closing) is
        raised here."""
        try:
            if self._sink.error is None:
                self._file.attrs[INDEX_CHECKSUM] = np.uint32(index_checksum(self._file))
            self._file.close()
        finally:
            self._sink.close()
        self._check()

    def _check(self) -> None:
        """Raise the first failed write, once."""
        if self._sink.error is not None and not self._reported:
            self._reported = True
            raise self._sink.error

    def __enter__(self) -> FlowCacheWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
            return
        with contextlib.suppress(OSError):  # an error is on its way out already: close cleanly, keep that one
            self.close()


class FlowCacheReader:
    """Random access to a flow cache by (drive, frame); picklable, so each data-loader worker reopens it.

    Every field read is checked against the CRC recorded when it was written
    and for finite values; a damaged one is refused with a line naming the
    file, drive and frame.
    """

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
            raise InputError(f"not a readable HDF5 file ({_one_line(exc)})", self.path) from None
        try:
            self._read_index()
        except BevmodError:
            self._file.close()
            raise
        except (KeyError, OSError, ValueError, TypeError, RuntimeError) as exc:
            self._file.close()
            raise InputError(
                f"not a complete bevmod flow cache ({_one_line(exc)})", self.path, hint=RECOMPUTE
            ) from None
        except BaseException:
            self._file.close()
            raise

    def _read_index(self) -> None:
        attrs = self._file.attrs
        layout = attrs.get("layout")
        if layout in OLD_LAYOUTS:
            raise StaleArtifactError(
                f"flow cache of an older layout ({layout}, {OLD_LAYOUTS[layout]})", self.path, hint=RECOMPUTE
            )
        if layout != LAYOUT:
            raise InputError(f"not a bevmod flow cache (layout {layout!r}, expected {LAYOUT!r})", self.path)
        self.provenance: dict[str, Any] = json.loads(attrs["provenance"])
        self.artifact_id: str = str(attrs["artifact_id"])
        self.labels_artifact_id: str = str(attrs["labels_artifact_id"])
        self.scale = float(attrs["scale"])
        self.config: dict[str, Any] = self.provenance["config"]
        self._rows: dict[tuple[str, int], int] = {}
        self._flow: dict[str, h5py.Dataset] = {}
        self._crc: dict[str, np.ndarray] = {}
        for drive, group in self._file.items():
            flow, frames, crc, done = group["flow"], group["frame"][:], group["crc32"][:], group["done"][:]
            if flow.shape[0] != len(frames) or len(done) != len(frames) or len(crc) != len(frames):
                raise ValueError(f"drive {drive}: flow, frame, crc32 and done have different lengths")
            if flow.compression or flow.shuffle or flow.fletcher32 or flow.scaleoffset is not None:
                raise ValueError(f"drive {drive}: the flow chunks are filtered, this layout stores them unfiltered")
            self._flow[drive], self._crc[drive] = flow, crc
            self._rows.update({(drive, int(frame)): row for row, frame in enumerate(frames) if done[row]})
        # Files written before the checksum was recorded have none; a damaged one is refused here.
        recorded = attrs.get(INDEX_CHECKSUM)
        if recorded is not None and int(recorded) != index_checksum(self._file):
            raise DamagedArtifactError(
                "damaged: its attributes, frames or checksums do not match the checksum recorded when it was written",
                self.path,
                hint=RECOMPUTE,
            )

    def frames(self) -> list[tuple[str, int]]:
        """Every (drive, frame) whose field is complete, sorted."""
        return sorted(self._rows)

    def drives(self) -> list[str]:
        return sorted({drive for drive, _ in self._rows})

    def has(self, drive: str, frame: int) -> bool:
        return (drive, frame) in self._rows

    def field_size(self, drive: str) -> tuple[int, int]:
        """(W, H) of the cached fields of ``drive``."""
        _, height, width, _ = self._flow[drive].shape
        return width, height

    def image_size(self, drive: str) -> tuple[int, int]:
        """(W, H) of the frames the flow of ``drive`` was computed from."""
        attrs = self._file[drive].attrs
        return int(attrs["image_width"]), int(attrs["image_height"])

    def flow(self, drive: str, frame: int) -> np.ndarray:
        """Flow from ``frame - 1`` to ``frame``: float32 (H, W, 2), (u, v) in pixels of the cached size.

        Refused (`InputError`) when its bytes do not match their CRC or it holds NaN or infinity.
        """
        _, chunk = self.raw_chunk(drive, frame)
        if zlib.crc32(chunk) != self.checksum(drive, frame):
            raise self._damaged(drive, frame, "its bytes do not match the checksum recorded when it was written")
        dataset = self._flow[drive]
        half = np.frombuffer(chunk, dataset.dtype).reshape(dataset.shape[1:])
        if not all_finite(half):
            raise self._damaged(drive, frame, "it holds NaN or infinity")
        return to_float32(half)

    def checksum(self, drive: str, frame: int) -> int:
        """The CRC-32 recorded for the stored bytes of one field."""
        return int(self._crc[drive][self._row(drive, frame)])

    def raw_chunk(self, drive: str, frame: int) -> tuple[int, bytes]:
        """(filter mask, bytes) of one field as stored, for copying it into another file of this layout."""
        row = self._row(drive, frame)
        try:
            return self._flow[drive].id.read_direct_chunk((row, 0, 0, 0))
        except (OSError, RuntimeError, ValueError) as exc:
            raise self._damaged(drive, frame, f"it cannot be read ({_one_line(exc)})") from None

    def _damaged(self, drive: str, frame: int, why: str) -> InputError:
        return DamagedArtifactError(
            f"damaged flow field of drive {drive} frame {frame}: {why}", self.path, hint=RECOMPUTE
        )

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
