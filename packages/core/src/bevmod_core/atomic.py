"""Write-then-rename, so that an interrupted stage never leaves a file a later stage takes as complete."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from bevmod_core.errors import InputError


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` only if the block succeeds."""
    target = Path(target)
    if target.is_dir():
        raise InputError("output path is a directory", target)
    parent = target.parent if str(target.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder: {exc.strerror}", parent) from None
    if not os.access(parent, os.W_OK):
        raise InputError("output folder is not writable", parent)
    tmp = parent / f".{target.name}.{os.getpid()}.partial"
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
