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
