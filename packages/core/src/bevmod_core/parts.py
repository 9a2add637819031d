"""Resumable work: a folder of finished parts beside an output, each verified before it is reused.

A stage that works in pieces (drives, segments of frames) writes each finished
piece as a part file in ``<output>.parts/``: under a temporary name first, then
its SHA-256 is recorded in ``<part>.sha256`` and the part renamed into place.
So a part is complete or absent whatever kills the run (kill -9 included),
and a rerun reuses only parts whose bytes still match their record: a part
damaged on disk, or one without a record, is discarded (and said so) and
recomputed. Only one run holds the folder at a time (`exclusive_lock`). When
the stage has merged the parts into its output, `PartsFolder.remove` deletes
the folder; leftovers of a killed run are removed by the next run.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from bevmod_core.atomic import exclusive_lock, output_errors, writable_folder
from bevmod_core.provenance import sha256_file

CHECKSUM_SUFFIX = ".sha256"
LOCK_NAME = "lock"


class PartsFolder:
    """``<output>.parts/``: use as a context manager (it locks the folder and clears a killed run's leftovers)."""

    def __init__(
        self,
        output: Path,
        command: str,
        log: Callable[[str], None] = lambda message: None,
        lock_name: str = LOCK_NAME,
    ):
        """``lock_name``: shards of one output working side by side each hold their own lock (e.g. ``lock-2-of-4``).

        A shard also holds a shared lock on the folder's main lock, so that the
        run that merges the shards (which holds the main lock alone) never
        starts while a shard is writing, and no shard starts while it merges.
        """
        self.output = Path(output)
        self.folder = self.output.with_name(self.output.name + ".parts")
        self.command = command
        self.log = log
        self.lock_name = lock_name
        self._lock: contextlib.ExitStack | None = None

    def __enter__(self) -> PartsFolder:
        writable_folder(self.folder, "parts folder")
        stack = contextlib.ExitStack()
        try:
            if self.lock_name != LOCK_NAME:
                stack.enter_context(exclusive_lock(self.folder / LOCK_NAME, self.command, self.output, shared=True))
            stack.enter_context(exclusive_lock(self.folder / self.lock_name, self.command, self.output))
        except BaseException:
            stack.close()
            raise
        self._lock = stack
        if self.lock_name == LOCK_NAME:  # alone on the folder: temporary files are a killed run's leftovers
            for leftover in self.folder.glob("*.partial"):
                leftover.unlink()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def path(self, name: str) -> Path:
        return self.folder / name

    def names(self) -> list[str]:
        """The part files present (those with a checksum record or not), sorted."""
        return sorted(
            p.name
            for p in self.folder.iterdir()
            if p.is_file() and not p.name.startswith(LOCK_NAME) and not _is_bookkeeping(p)
        )

    def verified(self, name: str) -> Path | None:
        """The part ``name`` if its bytes match its recorded checksum; a damaged or unrecorded part is discarded."""
        part, record = self.path(name), self.path(name + CHECKSUM_SUFFIX)
        if not part.is_file():
            record.unlink(missing_ok=True)
            return None
        try:
            expected = record.read_text().split()[0]
        except (FileNotFoundError, IndexError):
            self.discard(name, "it has no checksum record")
            return None
        if sha256_file(part) != expected:
            self.discard(name, "its bytes do not match the checksum recorded when it was written")
            return None
        return part

    def discard(self, name: str, why: str) -> None:
        self.log(f"discarding part {self.path(name)}: {why}; its work is done again")
        self.path(name).unlink(missing_ok=True)
        self.path(name + CHECKSUM_SUFFIX).unlink(missing_ok=True)

    @contextlib.contextmanager
    def write(self, name: str, needed_bytes: int | None = None) -> Iterator[Path]:
        """Yield a temporary path for part ``name``; when the block succeeds, record its checksum and rename it."""
        tmp = self.path(f".{name}.{os.getpid()}.partial")
        record_tmp = self.path(f".{name}{CHECKSUM_SUFFIX}.{os.getpid()}.partial")
        # The clean-up inside the error mapping: the free space a full disk's line reports is without the temporary file.
        with output_errors(self.output, needed_bytes):
            try:
                yield tmp
                checksum = sha256_file(tmp)
                record_tmp.write_text(f"{checksum}  {name}\n")
                # The record first: a part is never unrecorded.
                os.replace(record_tmp, self.path(name + CHECKSUM_SUFFIX))
                os.replace(tmp, self.path(name))
            finally:
                tmp.unlink(missing_ok=True)
                record_tmp.unlink(missing_ok=True)

    def remove(self) -> None:
        """Delete the folder once its parts are merged into the output."""
        shutil.rmtree(self.folder, ignore_errors=True)


def _is_bookkeeping(path: Path) -> bool:
    return path.name.endswith(CHECKSUM_SUFFIX) or path.name.endswith(".partial")
