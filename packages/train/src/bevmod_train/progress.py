"""Training progress: a `bevmod_core.progress.Progress` that may also show a live status beside a task.

The CLI's bar implements `TrainProgress` and shows the loss and samples per
second beside the epoch's step counter; any plain `Progress` works too and
just shows no status.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from bevmod_core.progress import Progress


@runtime_checkable
class TrainProgress(Progress, Protocol):
    def status(self, key: str, text: str) -> None:
        """Replace the short text shown beside task ``key``."""


def show_status(progress: Progress, key: str, text: str) -> None:
    if isinstance(progress, TrainProgress):
        progress.status(key, text)
