"""What the user sees: a stderr console, rich progress bars, and the one-line error."""

from __future__ import annotations

import sys

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

err = Console(stderr=True, soft_wrap=True)  # a message is one line, whatever the width
# Piped or redirected, results keep their lines and tables whole (rich would fold them to 80 columns).
out = Console(soft_wrap=True, width=None if sys.stdout.isatty() else 200)


class RichProgress:
    """A `bevmod_core.progress.Progress` drawn as rich bars with an M/N column on stderr."""

    def __init__(self) -> None:
        self._bars = Progress(
            TextColumn("[progress.description]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=err,
            transient=False,
        )
        self._tasks: dict[str, TaskID] = {}

    def __enter__(self) -> RichProgress:
        self._bars.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._bars.stop()

    def start(self, key: str, description: str, total: int | None) -> None:
        self._tasks[key] = self._bars.add_task(description, total=total)

    def advance(self, key: str, steps: int = 1) -> None:
        self._bars.advance(self._tasks[key], steps)

    def log(self, message: str) -> None:
        self._bars.console.print(message, markup=False, highlight=False)
