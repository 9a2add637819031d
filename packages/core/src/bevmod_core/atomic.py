"""Writing outputs safely: write-then-rename, one writer at a time, and disk errors as one clear line.

Every stage writes through these, so that an interrupted stage never leaves a
file a later stage takes as complete, two runs never write the same output,
and a full disk or a read-only place is a user error naming the output (exit
1), not a traceback.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from bevmod_core.errors import InputError

# errnos that mean "this place cannot take the output", whatever the stage: the user's to fix.
_PLACE_ERRNOS = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
}


def place_problem(exc: BaseException) -> str | None:
    """The user-facing reason when ``exc`` (or what caused it) is a full disk, a quota or a read-only place.

    h5py and other C libraries often raise a plain ``OSError`` whose errno is
    unset but whose text carries the C library's message; both are recognised.
    """
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError):
            if current.errno in _PLACE_ERRNOS:
                return _PLACE_ERRNOS[current.errno]
            text = str(current)
            for code, reason in _PLACE_ERRNOS.items():
                if f"errno = {code}," in text or os.strerror(code) in text:
                    return reason
        current = current.__cause__ or current.__context__
    return None


def free_bytes(path: Path) -> int | None:
    """Free bytes on the file system holding ``path`` (its nearest existing parent), None if unknown."""
    path = Path(path).absolute()
    for candidate in (path, *path.parents):
        if candidate.exists():
            try:
                return shutil.disk_usage(candidate).free
            except OSError:
                return None
    return None


def _megabytes(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n < 10e9 else f"{n / 1e9:.1f} GB"


def place_error(target: Path, reason: str, needed_bytes: int | None = None) -> InputError:
    """The one-line error for an output that could not be written, with the space asked for and free."""
    hint = None
    if reason.startswith("no space") or reason.startswith("disk quota"):
        free = free_bytes(target)
        parts = []
        if needed_bytes is not None:
            parts.append(f"it needs about {_megabytes(needed_bytes)}")
        if free is not None:
            parts.append(f"{_megabytes(free)} free")
        hint = (
            "; ".join(parts) + "; free space or choose another output"
            if parts
            else "free space or choose another output"
        )
    else:
        hint = "choose a writable output"
    return InputError(f"cannot write the output: {reason}", target, hint=hint)


@contextlib.contextmanager
def output_errors(target: Path, needed_bytes: int | None = None) -> Iterator[None]:
    """Turn a full disk, a quota or a read-only place met inside the block into one `InputError` naming ``target``."""
    try:
        yield
    except InputError:
        raise
    except (OSError, RuntimeError) as exc:  # h5py and torch.save wrap disk errors in RuntimeError at times
        reason = place_problem(exc)
        if reason is None:
            raise
        raise place_error(Path(target), reason, needed_bytes) from None


def writable_folder(folder: Path, what: str = "output folder") -> Path:
    """Create ``folder`` if needed and check it can take files; a file in its place or a read-only one is refused."""
    folder = Path(folder) if str(folder) else Path(".")
    if folder.exists() and not folder.is_dir():
        raise InputError(f"the {what} is an existing file, not a folder", folder, hint="choose a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InputError(f"a file is in the way of the {what}", folder, hint="choose another folder") from None
    except OSError as exc:
        raise place_error(folder, place_problem(exc) or exc.strerror or str(exc)) from None
    if not os.access(folder, os.W_OK):
        raise InputError(f"the {what} is not writable", folder, hint="choose a writable output")
    return folder


@contextlib.contextmanager
def atomic_path(target: Path, needed_bytes: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` only if the block succeeds.

    A full disk or a read-only place inside the block is one `InputError`
    naming ``target``; the temporary file is removed in every case.
    """
    target = Path(target)
    if target.is_dir():
        raise InputError("output path is a folder", target, hint="give a file name")
    parent = writable_folder(target.parent)
    tmp = parent / f".{target.name}.{os.getpid()}.partial"
    try:
        with output_errors(target, needed_bytes):
            yield tmp
            os.replace(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def exclusive_lock(lock_file: Path, command: str, output: Path, shared: bool = False) -> Iterator[None]:
    """Hold an exclusive lock on ``lock_file`` for the block; a second writer gets one line and exit 1.

    The kernel drops a ``flock`` when its process dies, so a killed run never
    leaves the lock held, and a stale lock file is harmless. ``shared``: a
    shared lock instead, which many holders may have at once but never beside
    an exclusive one (shards of one output share the folder's lock; the run
    that merges them holds it alone).
    """
    lock_file = Path(lock_file)
    writable_folder(lock_file.parent)
    with output_errors(lock_file), open(lock_file, "a") as handle:
        try:
            fcntl.flock(handle, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(
                f"another `bevmod {command}` is writing this output",
                output,
                hint="wait for it, or choose another output",
            ) from None
        yield
