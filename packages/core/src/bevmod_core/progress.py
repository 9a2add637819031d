"""How library code reports progress without knowing who shows it.

Stages take a `Progress`; the CLI passes one that draws rich bars on stderr,
Python users get `NullProgress` by default.
"""

from __future__ import annotations

from typing import Protocol


class Progress(Protocol):
    def start(self, key: str, description: str, total: int | None) -> None:
        """Open a task (a drive, a stage) with ``total`` steps (None when unknown)."""

    def advance(self, key: str, steps: int = 1) -> None:
        """Mark ``steps`` more steps of task ``key`` done."""

    def log(self, message: str) -> None:
        """A line for the user (stderr in the CLI)."""


class NullProgress:
    """Shows nothing."""

    def start(self, key: str, description: str, total: int | None) -> None:
        pass

    def advance(self, key: str, steps: int = 1) -> None:
        pass

    def log(self, message: str) -> None:
        pass
