"""Helpers for the packages' tests that need the machine's help: a small file system to fill up.

Imported by tests only; pytest is imported where it is used, so the package
does not depend on it.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path


class CannotMountError(RuntimeError):
    """This machine does not let this process mount a tmpfs (no `mount`, or not allowed)."""


@contextlib.contextmanager
def tmpfs(size_bytes: int, read_only: bool = False, prefix: str = "bevmod-full-disk-") -> Iterator[Path]:
    """A fresh tmpfs of ``size_bytes`` (read-only if asked) mounted on a temporary folder, unmounted after."""
    if shutil.which("mount") is None:
        raise CannotMountError("no `mount` command here to make a small file system")
    folder = Path(tempfile.mkdtemp(prefix=prefix))
    options = f"size={max(4, size_bytes // 1024)}k" + (",ro" if read_only else "")
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True, text=True
    )
    if result.returncode != 0:
        folder.rmdir()
        raise CannotMountError(f"cannot mount a small tmpfs (needs root): {result.stderr.strip()[:120]}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)
        with contextlib.suppress(OSError):
            folder.rmdir()


@contextlib.contextmanager
def small_filesystem(size_bytes: int) -> Iterator[Path]:
    """A fresh tmpfs of ``size_bytes`` to fill up; the test is skipped where mounting is not allowed."""
    import pytest

    with contextlib.ExitStack() as stack:
        try:
            folder = stack.enter_context(tmpfs(size_bytes))
        except CannotMountError as exc:
            pytest.skip(str(exc))
        yield folder


def normalised_mcap(path: Path) -> bytes:
    """A bevmod MCAP's bytes with its creation time blanked, and the checksums that cover it: the fields that
    differ between two identical runs (the metadata's ``json_crc32`` and the data section's CRC)."""
    import re
    import struct

    data = bytearray(Path(path).read_bytes())
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    if summary_start >= 13 and data[summary_start - 13] == 0x0F:  # the DataEnd record just before the summary
        data[summary_start - 4 : summary_start] = b"----"
    text = re.sub(rb"(json_crc32\x08\x00\x00\x00)[0-9a-f]{8}", rb"\g<1>--------", bytes(data))
    return re.sub(rb'"created_utc": "[^"]*"', b'"created_utc": "-"', text)
