"""The error hierarchy: every error a user can cause is a `BevmodError`.

The CLI prints a `BevmodError` as one line (``error: <message>``) and exits 1;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from os import PathLike


class BevmodError(Exception):
    """A problem with the user's input or configuration, not with bevmod."""

    def __init__(self, message: str, path: str | PathLike[str] | None = None, hint: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.hint = hint
        super().__init__(self.one_line())

    def one_line(self) -> str:
        text = f"{self.path}: {self.message}" if self.path else self.message
        return f"{text} ({self.hint})" if self.hint else text

    def __reduce__(self) -> tuple[object, ...]:
        # Pickled whole (a worker process sends its error to the parent): the same message, path and hint there.
        return (type(self), (self.message, self.path, self.hint))


class InputError(BevmodError):
    """A file or folder is missing, unreadable or not what was expected."""


class KittiFormatError(InputError):
    """A KITTI raw file does not follow the devkit's format."""


class ConfigError(BevmodError):
    """An option or configuration value is invalid."""


class StaleArtifactError(BevmodError):
    """An artifact was made from other inputs or another configuration than the one given."""


class DamagedArtifactError(InputError):
    """An artifact's bytes are not those it was written with (a checksum, a CRC or its own structure says so)."""


class WorkerDiedError(BevmodError):
    """A worker process died (the out-of-memory killer, kill -9) while doing a job; what it finished is kept."""
