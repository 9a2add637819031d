"""What a run leaves for people: the metrics log (JSON lines and CSV), the curves (PNG) and the run's log.

The metrics files are rewritten from the run's history after every epoch, so
after a resume they hold exactly the epochs the checkpoints hold.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
from pathlib import Path
from typing import Any

from bevmod_core.atomic import atomic_path, output_errors


def drives_in_words(names: list[str] | tuple[str, ...], listed_in: str) -> str:
    """Drives for a line a person reads: by name when few; when many, how many and the first and last, and which
    file ``listed_in`` names them all."""
    if len(names) <= 8:
        return f"drives {', '.join(names)}"
    return f"{len(names)} drives, {names[0]} .. {names[-1]} ({listed_in} names them)"


METRIC_COLUMNS = (
    "epoch",
    "train_loss",
    "val_loss",
    "val_moving_iou",
    "val_static_iou",
    "val_threshold",
    "val_moving_iou_at_threshold",
    "val_flip_average",
    "val_other_threshold",
    "val_plain_moving_iou_at_threshold",
    "val_flip_moving_iou_at_threshold",
    "lr",
    "samples_per_s",
    "seconds",
)


def write_metrics(run_dir: Path, history: list[dict[str, Any]]) -> None:
    with atomic_path(run_dir / "metrics.jsonl") as tmp:
        tmp.write_text("".join(json.dumps(row) + "\n" for row in history))
    with atomic_path(run_dir / "metrics.csv") as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        writer.writeheader()
        writer.writerows(history)


def write_curves(run_dir: Path, history: list[dict[str, Any]]) -> Path:
    """``curves.png``: training and validation loss, validation moving and static IoU, per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [row["epoch"] for row in history]
    fig, (loss_ax, iou_ax) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    loss_ax.plot(epochs, [row["train_loss"] for row in history], "o-", label="train")
    loss_ax.plot(epochs, [row["val_loss"] for row in history], "o-", label="validation")
    loss_ax.set(xlabel="epoch", ylabel="weighted BCE", title="loss")
    iou_ax.plot(epochs, [row["val_moving_iou"] for row in history], "o-", color="tab:red", label="moving")
    iou_ax.plot(epochs, [row["val_static_iou"] for row in history], "o-", color="tab:blue", label="static")
    iou_ax.set(xlabel="epoch", ylabel="IoU", title="validation IoU", ylim=(0, 1))
    for ax in (loss_ax, iou_ax):
        ax.grid(alpha=0.3)
        ax.legend()
    path = run_dir / "curves.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return path


class RunLog:
    """Appends timestamped lines to ``log.txt`` in the run and passes them on to the user."""

    def __init__(self, path: Path, show: Any):
        self.path, self.show = path, show

    def __call__(self, message: str) -> None:
        stamp = dt.datetime.now().isoformat(timespec="seconds")
        with output_errors(self.path), open(self.path, "a") as f:  # a full disk: one line naming log.txt
            f.write(f"{stamp} {message}\n")
        self.show(message)
