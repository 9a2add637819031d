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
    """A `bevmod_train.progress.TrainProgress` drawn as rich bars on stderr: M/N, a status (loss, samples/s), times.

    A finished bar leaves the display (the stages log a line for what they finished): rich redraws every bar it
    holds ten times a second, holding the GIL, and a chain over hundreds of drives opens a bar per drive. Off a
    terminal nothing is drawn, so nothing is redrawn either. Measured: with 962 finished bars on display the
    training steps of `bevmod reproduce` ran at 14 instead of 29 samples/s.
    """

    def __init__(self) -> None:
        self._bars = Progress(
            TextColumn("[progress.description]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[status]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=err,
            transient=False,
            auto_refresh=err.is_terminal,
        )
        self._tasks: dict[str, TaskID] = {}

    def __enter__(self) -> RichProgress:
        self._bars.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._bars.stop()

    def start(self, key: str, description: str, total: int | None) -> None:
        self._tasks[key] = self._bars.add_task(description, total=total, status="")

    def advance(self, key: str, steps: int = 1) -> None:
        task = self._tasks[key]
        self._bars.advance(task, steps)
        if next(t for t in self._bars.tasks if t.id == task).finished:  # the displayed tasks: a handful
            self._bars.remove_task(task)
            del self._tasks[key]

    def status(self, key: str, text: str) -> None:
        if key in self._tasks:  # a finished task has left the display
            self._bars.update(self._tasks[key], status=text)

    def log(self, message: str) -> None:
        self._bars.console.print(message, markup=False, highlight=False)
