"""`verify(path)`: read every chunk, field and member of an artifact (or of every artifact in a folder) and say
which are damaged, as ``mcap doctor`` and ``h5check`` do (`bevmod info --verify`).

The stages check what they read as they read it (`bevmod_core.labels`, `bevmod_core.flowcache`,
`check_zip` for checkpoints); this reads all of it, whether a stage would or not, and goes on past the first
damage so that the answer names every damaged part:

- an MCAP (labels, predictions): the summary against the footer's CRC, each chunk against its CRC, the whole
  data section (message indexes and metadata too) against the CRC in its end record, bevmod's metadata against
  the CRC recorded beside it, and for labels every message of every frame through `LabelsReader`;
- a flow cache: its index against the checksum recorded at close, every field against its CRC;
- a checkpoint (torch's zip archive): every member against its CRC-32, then torch's own reading of it;
- JSON and JSON Lines files (``run.json``, ``report.json``, ``metrics.jsonl``): that they parse, and where the file
  records its own checksum (a ``sha256`` of the rest, as ``run.json`` does) that it matches; elsewhere a changed
  value that still parses is not found.
"""

from __future__ import annotations

import json
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from bevmod_core.errors import BevmodError, DamagedArtifactError, InputError
from bevmod_core.provenance import sha256_json

SUFFIXES = {".mcap": "MCAP", ".h5": "flow cache", ".hdf5": "flow cache", ".pt": "checkpoint", ".pth": "checkpoint",
            ".ckpt": "checkpoint", ".json": "JSON", ".jsonl": "JSON Lines"}  # fmt: skip


@dataclass
class Verified:
    """One artifact read whole: what was read, and one line per damaged part (none: intact)."""

    path: Path
    kind: str
    checked: str = ""
    damage: list[str] = field(default_factory=list)

    @property
    def intact(self) -> bool:
        return not self.damage


def verify(path: Path) -> list[Verified]:
    """Every artifact at ``path`` (a file, or the files of a run, report or demo folder), each read whole."""
    path = Path(path)
    if not path.exists():
        raise InputError("does not exist", path)
    if path.is_file():
        if path.suffix.lower() not in SUFFIXES:
            raise InputError("not a kind of artifact bevmod verifies", path, hint=f"one of {', '.join(SUFFIXES)}")
        return [verify_file(path)]
    files = sorted(
        p
        for p in path.rglob("*")
        if p.is_file()
        and p.suffix.lower() in SUFFIXES
        and not any(part.startswith(".") or part.endswith(".parts") for part in p.relative_to(path).parts)
    )
    if not files:
        raise InputError("holds no artifact bevmod verifies", path, hint=f"files ending in {', '.join(SUFFIXES)}")
    return [verify_file(p) for p in files]


def verify_file(path: Path) -> Verified:
    kind = SUFFIXES[path.suffix.lower()]
    result = Verified(path, kind)
    check = {"MCAP": _mcap, "flow cache": _flow_cache, "checkpoint": _checkpoint}.get(kind, _json)
    try:
        check(path, result)
    except BevmodError as exc:  # the part that could not be read stops the rest of this file
        result.damage.append(exc.message if exc.path == str(path) else exc.one_line())
    return result


def check_zip(path: Path, hint: str) -> None:
    """Refuse a zip archive (torch.save's checkpoints) that is malformed or whose members do not match their CRC-32.

    torch does not check them when it loads. A member recorded with CRC 0 and bytes in it was written without a
    CRC (torch can be told not to compute them) and is not checked.
    """
    try:
        is_zip = zipfile.is_zipfile(path)
    except zipfile.BadZipFile as exc:  # its end record says something no torch archive says
        raise DamagedArtifactError(f"damaged: {exc}", path, hint=hint) from None
    if not is_zip:
        raise InputError("not a readable checkpoint (not the zip archive torch.save writes: damaged, or no checkpoint)",
                         path, hint=hint)  # fmt: skip
    member = "the archive's directory"
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                member = info.filename
                if info.CRC == 0 and info.file_size:
                    continue
                with archive.open(info) as stream:
                    while stream.read(1 << 20):  # zipfile compares the CRC once the member is read to its end
                        pass
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError, zlib.error) as exc:
        raise DamagedArtifactError(f"damaged: {member}: {exc}", path, hint=hint) from None


def _mcap(path: Path, result: Verified) -> None:
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader
    from mcap.stream_reader import StreamReader
    from zstandard import ZstdError

    from bevmod_core.labels import DATASET_METADATA, LabelsReader
    from bevmod_core.mcapcheck import check_summary, chunk_records, metadata_json

    hint = "make it again with the command that wrote it"
    with open(path, "rb") as stream:
        try:
            check_summary(stream, path, hint)
            reader = SeekingReader(stream)
            summary = reader.get_summary()
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        except (McapError, ValueError, EOFError, UnicodeDecodeError) as exc:
            raise DamagedArtifactError(f"damaged: not a readable MCAP file ({exc})", path) from None
        if summary is None:
            raise DamagedArtifactError("damaged or incomplete: no summary section", path)
        if DATASET_METADATA in metadata:
            result.kind = "labels MCAP"
        elif "bevmod.predictions" in metadata:
            result.kind = "predictions MCAP"
        for number, index in enumerate(summary.chunk_indexes):
            stream.seek(index.chunk_start_offset)
            try:
                chunk_records(stream.read(index.chunk_length), index.compression, index.uncompressed_size)
            except ValueError as exc:
                end = index.chunk_start_offset + index.chunk_length
                result.damage.append(f"chunk {number} (bytes {index.chunk_start_offset}-{end}): {exc}")
        stream.seek(0)
        try:
            records = sum(1 for _ in StreamReader(stream, validate_crcs=True).records)
        # What the mcap package raises for damaged bytes, its decompressors' errors included (lz4's RuntimeError)
        except (McapError, ValueError, EOFError, UnicodeDecodeError, struct.error, RuntimeError, ZstdError) as exc:
            if not result.damage:  # a damaged chunk fails this pass too: it was named above
                result.damage.append(f"the data section (message indexes, metadata) is damaged ({exc})")
            records = 0
    for name, record in metadata.items():
        if name.startswith("bevmod."):
            try:
                metadata_json(record, name, path, hint)
            except BevmodError as exc:
                result.damage.append(exc.message)
    messages = summary.statistics.message_count if summary.statistics else 0
    result.checked = f"{len(summary.chunk_indexes)} chunks, {messages} messages, {records} records"
    if DATASET_METADATA in metadata and not result.damage:
        with LabelsReader(path) as labels:
            for key in labels.frames:
                for read in (labels.record, labels.bev, labels.front_view, labels.T_world_camera):
                    read(key.drive, key.frame)
                if key.has_image:
                    labels.image(key.drive, key.frame)
                if labels.has_depth(key.drive, key.frame):
                    labels.depth(key.drive, key.frame)
        result.checked += f", every message of {len(labels.frames)} frames"


def _flow_cache(path: Path, result: Verified) -> None:
    from bevmod_core.flowcache import FlowCacheReader

    with FlowCacheReader(path) as cache:
        frames = cache.frames()
        for drive, frame in frames:
            try:
                cache.flow(drive, frame)
            except BevmodError as exc:
                result.damage.append(exc.message)
    result.checked = f"index, {len(frames)} fields"


def _checkpoint(path: Path, result: Verified) -> None:
    hint = "use another copy, or train it again"
    check_zip(path, hint)
    import torch

    try:
        torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a file it cannot read; its CRCs matched
        raise InputError(f"its members are intact but torch cannot read it ({type(exc).__name__})", path) from None
    with zipfile.ZipFile(path) as archive:
        result.checked = f"{len(archive.infolist())} archive members, loaded"


def _json(path: Path, result: Verified) -> None:
    try:
        text = path.read_text()
        lines = text.splitlines() if path.suffix.lower() == ".jsonl" else [text]
        values = []
        for number, line in enumerate(lines, 1):
            try:
                values.append(json.loads(line))
            except ValueError as exc:
                where = f"line {number}: " if len(lines) > 1 else ""
                result.damage.append(f"{where}not JSON ({exc})")
    except (OSError, UnicodeDecodeError) as exc:
        result.damage.append(f"cannot be read ({exc})")
        return
    recorded = values[0].get("sha256") if len(values) == 1 and isinstance(values[0], dict) else None
    if recorded is None:
        result.checked = "parses (no checksum is recorded for it)"
    elif recorded != sha256_json({k: v for k, v in values[0].items() if k != "sha256"}):
        result.damage.append("does not match the checksum recorded when it was written")
    else:
        result.checked = "parses, and matches the checksum recorded in it"
