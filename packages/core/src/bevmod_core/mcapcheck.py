"""What the MCAP format (and bevmod's own records in it) offer to tell a damaged file from an intact one.

An MCAP file carries a CRC-32 of its summary section (in the footer) and of
every chunk's uncompressed records (in the chunk); the `mcap` package checks
neither when it seeks. bevmod's metadata records (``bevmod.dataset``,
``bevmod.predictions``) lie in the data section, which only the CRC of the whole
data section covers, so their writers record a CRC-32 of the JSON beside it
(``json_crc32``): a reader can check the metadata without reading the file.
The message indexes have no checksum of their own; `bevmod_core.labels` checks
them against the summary's statistics and the messages they point at.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any, BinaryIO

from bevmod_core.errors import DamagedArtifactError

MAGIC = b"\x89MCAP0\r\n"
_FOOTER = 1 + 8 + 20  # opcode, record length, summary start, summary offset start, summary CRC
JSON_KEY, CRC_KEY = "json", "json_crc32"


def metadata_record(document: dict[str, Any]) -> dict[str, str]:
    """The map of a bevmod metadata record: the JSON and its CRC-32 (8 hex digits, so that two runs that differ
    in their creation time alone lay out their files alike), for `metadata_json` to check."""
    text = json.dumps(document, sort_keys=True)
    return {JSON_KEY: text, CRC_KEY: f"{zlib.crc32(text.encode()):08x}"}


def metadata_json(record: dict[str, str], name: str, path: Path, hint: str) -> dict[str, Any]:
    """The JSON of a bevmod metadata record, checked against its CRC where the writer recorded one.

    Files written before the CRC was recorded have none and are read as they are.
    """
    text = record.get(JSON_KEY)
    if text is None:
        raise DamagedArtifactError(f"damaged: the '{name}' metadata record has no JSON", path, hint=hint)
    crc = record.get(CRC_KEY)
    if crc is not None and crc != f"{zlib.crc32(text.encode()):08x}":
        raise DamagedArtifactError(
            f"damaged: the '{name}' metadata does not match the checksum recorded when it was written", path, hint=hint
        )
    try:
        document = json.loads(text)
    except ValueError as exc:
        raise DamagedArtifactError(f"damaged: the '{name}' metadata is not JSON ({exc})", path, hint=hint) from None
    if not isinstance(document, dict):
        raise DamagedArtifactError(f"damaged: the '{name}' metadata is not a JSON object", path, hint=hint)
    return document


def check_summary(stream: BinaryIO, path: Path, hint: str) -> None:
    """Check the summary section (schemas, channels, chunk and metadata indexes, statistics) against the footer's CRC.

    A file whose footer records no CRC (0, as the format allows) passes; one without a summary is left to the reader.
    The stream is left at its start.
    """
    try:
        _check_summary(stream, path, hint)
    finally:
        stream.seek(0)


def _check_summary(stream: BinaryIO, path: Path, hint: str) -> None:
    size = stream.seek(0, 2)
    if size < len(MAGIC) * 2 + _FOOTER:
        return
    stream.seek(size - len(MAGIC) - _FOOTER)
    footer = stream.read(_FOOTER + len(MAGIC))
    if footer[-len(MAGIC) :] != MAGIC or footer[0] != 0x02:
        return  # not an MCAP footer: the reader says so in its own words
    summary_start, _, crc = struct.unpack_from("<QQI", footer, 9)
    if summary_start == 0 or crc == 0:
        return
    footer_start = size - len(MAGIC) - _FOOTER
    if not 0 < summary_start <= footer_start:
        raise DamagedArtifactError(f"damaged: the footer points at byte {summary_start}", path, hint=hint)
    stream.seek(summary_start)
    covered = stream.read(footer_start + _FOOTER - 4 - summary_start)  # up to the CRC field itself
    if zlib.crc32(covered) != crc:
        raise DamagedArtifactError(
            f"damaged: the summary section (bytes {summary_start}-{footer_start}) does not match its CRC",
            path,
            hint=hint,
        )


def chunk_records(raw: bytes, compression: str, uncompressed_size: int) -> bytes:
    """The uncompressed records of the Chunk record ``raw``, as its chunk index describes it, checked against the
    chunk's CRC; `ValueError` saying what is wrong when they are not what was written."""
    # opcode 1, length 8, start 8, end 8, uncompressed size 8, crc 4, compression (4 + n), records length 8
    if len(raw) < 49:
        raise ValueError("the chunk is shorter than its header")
    opcode, length, _, _, size, crc, name_len = struct.unpack_from("<BQQQQII", raw)
    if (
        opcode != 0x06
        or length != len(raw) - 9
        or size != uncompressed_size
        or raw[41 : 41 + name_len] != compression.encode()
        or 49 + name_len > len(raw)
        or struct.unpack_from("<Q", raw, 41 + name_len)[0] != len(raw) - 49 - name_len
    ):
        raise ValueError("the chunk's header does not match the chunk index")
    records = decompress(raw[49 + name_len :], compression, size)
    if len(records) != size or (crc != 0 and zlib.crc32(records) != crc):
        raise ValueError("the chunk's records do not match its CRC")
    return records


def decompress(data: bytes, compression: str, size: int) -> bytes:
    """A chunk's records; `ValueError` when the compressed bytes are damaged, whatever the codec says."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"the chunk cannot be decompressed (zstd: {exc})") from None
    if compression == "lz4":
        import lz4.frame

        try:
            return lz4.frame.decompress(data)
        except RuntimeError as exc:  # lz4 reports damage as a RuntimeError
            raise ValueError(f"the chunk cannot be decompressed (lz4: {exc})") from None
    raise ValueError(f"unknown chunk compression {compression!r}")
