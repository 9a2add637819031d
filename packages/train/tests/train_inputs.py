"""The tests' inputs: the real KITTI sample as several drives, labelled and with its flow cache; a small configuration.

The real drive's six imaged frames give five samples per drive (frame 0 has
no predecessor). In them its four labelled cars are parked, so an override
(the label stage's manual refinement) marks the nearest, track 0, as moving:
the tests then have both targets.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from bevmod_core.grid import BEVGrid
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_train.config import TrainConfig, preset

DRIVE = "2011_09_26_drive_0001_sync"
DRIVES = ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync", "2011_09_26_drive_0003_sync")


@dataclass(frozen=True)
class Inputs:
    labels: Path
    flow: Path


def kitti_copy(kitti_sample: Path, root: Path, drives: tuple[str, ...]) -> Path:
    """A KITTI root holding the real drive under each of the names ``drives``."""
    date = root / "2011_09_26"
    date.mkdir(parents=True)
    for calib in (kitti_sample / "2011_09_26").glob("calib_*.txt"):
        shutil.copy(calib, date / calib.name)
    for name in drives:
        shutil.copytree(kitti_sample / "2011_09_26" / DRIVE, date / name)
    return root


def labelled(kitti_sample: Path, folder: Path, drives: tuple[str, ...], config: LabelConfig | None = None) -> Inputs:
    root = kitti_copy(kitti_sample, folder / "kitti", drives)
    inputs = Inputs(folder / "labels.mcap", folder / "flow.h5")
    overrides = folder / "overrides.json"
    moving_car = [{"drive": name, "track_id": 0, "state": "moving", "note": "test: a moving car"} for name in drives]
    overrides.write_text(json.dumps({"overrides": moving_car}))
    label_kitti(root, inputs.labels, config, overrides_path=overrides)
    flow_cache(inputs.labels, inputs.flow, FlowConfig(scale=0.5), workers=1)
    return inputs


def small_config(variant: str = "flow", model: dict | None = None, **changes) -> TrainConfig:
    """The tiny preset at 128x48 on a 1 m grid, batch 2, no workers, one thread, drive 0003 held out."""
    config = preset("tiny", variant, epochs=2, batch_size=2, workers=0, threads=1, val_drives=("*_0003_sync",),
                    precision="fp32")  # fmt: skip
    small = dataclasses.replace(config.model, input_size=(128, 48), grid=BEVGrid(cell=1.0), **(model or {}))
    return config.with_changes(model=small, **changes)
