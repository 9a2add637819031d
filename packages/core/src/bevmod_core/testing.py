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


@contextlib.contextmanager
def small_filesystem(size_bytes: int) -> Iterator[Path]:
    """A fresh tmpfs of ``size_bytes`` mounted on a temporary folder; the test is skipped where mounting is not allowed."""
    import pytest

    if shutil.which("mount") is None:
        pytest.skip("no `mount` command here to make a small file system")
    folder = Path(tempfile.mkdtemp(prefix="bevmod-full-disk-"))
    size_kib = max(4, size_bytes // 1024)
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(folder)], capture_output=True, text=True
    )
    if result.returncode != 0:
        folder.rmdir()
        pytest.skip(f"cannot mount a small tmpfs to fill up (needs root): {result.stderr.strip()[:120]}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)
        with contextlib.suppress(OSError):
            folder.rmdir()
