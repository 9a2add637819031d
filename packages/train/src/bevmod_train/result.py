"""What `bevmod_train.train` returns: how the run ended, and its best and last epochs as validation scored them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class EpochScore:
    """One epoch on the validation drives: moving IoU at the threshold chosen there, with or without flip averaging."""

    epoch: int
    moving_iou: float | None  # None: no moving cell to find and none found
    threshold: float
    flip_average: bool

    @classmethod
    def of(cls, row: dict[str, Any]) -> EpochScore:
        """From a row of the run's metrics (`bevmod_train.records.METRIC_COLUMNS`)."""
        return cls(
            epoch=int(row["epoch"]),
            moving_iou=row["val_moving_iou_at_threshold"],
            threshold=float(row["val_threshold"]),
            flip_average=bool(row.get("val_flip_average", False)),
        )


@dataclass(frozen=True)
class TrainingResult:
    status: str  # "completed", "early stop after epoch N: <why>", or "stopped: <why>" (a non-finite loss)
    run: Path
    epochs_done: int
    best: EpochScore | None  # the epoch best.pt holds; None before the first epoch ended
    last: EpochScore | None  # the epoch last.pt holds
    samples: dict[str, int]  # {"train": n, "val": n}
    split: dict[str, list[str]]  # {"train": drives, "val": drives}
    initialisation: str
    processes: int
    device: str

    @property
    def failed(self) -> bool:
        """A non-finite loss stopped it: the run did not finish its work (an early stop did)."""
        return self.status.startswith("stopped:")

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "run": str(self.run)}
