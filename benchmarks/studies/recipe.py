"""The measurements behind the `tiny` recipe: one training run per lever, scored on the same validation drives.

    python -m benchmarks.studies.recipe data DIR              # the benchmarks (about 15 minutes on 2 cores)
    python -m benchmarks.studies.recipe run DIR NAME --variant depth --set epochs=12 --set model.lift_depth_bins=48
    python -m benchmarks.studies.recipe run DIR NAME --train many --set epochs=12 --set dice_weight=1.0
    python -m benchmarks.studies.recipe run DIR NAME --set "model.input_size=[320, 192]"

`data` makes, with `bevmod synth` at 621x188 (Velodyne scans included), label
(vehicles, with depth) and flow (the defaults):

- the validation drives, 57-64 of seed 100 (8 x 20 frames), on which every run
  chooses its best epoch and threshold and is compared here;
- training set `long`: drives 1-56 of seed 100, 20 frames each (1,064 samples);
- training set `many`: drives 101-313 of seed 300, 6 frames each (1,065 samples):
  about the same number of samples from four times the scenes.

`run` trains the `tiny` preset of a variant on one training set with fields of
its configuration changed (`--set`, as `bevmod train --set`), then appends a
line to DIR/results.jsonl: the lever, the best epoch, the validation moving
IoU at its threshold, minutes and load. docs/experiments.md's recipe table
comes from these lines. The reproduction's test drives (another seed) are
never used here.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import time
from pathlib import Path
from typing import Any

from benchmarks.common import drive_names, machine, record, study_commands
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_train import configure, parse_sets, train

VALIDATION = (100, 57, 8, 20)  # seed, first drive, drives, frames
TRAINING = {"long": (100, 1, 56, 20), "many": (300, 101, 213, 6)}
SIZE = "621x188"


def make_data(folder: Path, workers: int) -> None:
    kitti = folder / "kitti"
    for seed, first, drives, frames in (VALIDATION, *TRAINING.values()):
        command = ["bevmod", "synth", str(kitti), "--drives", str(drives), "--frames", str(frames), "--seed",
                   str(seed), "--first-drive", str(first), "--size", SIZE, "--workers", str(workers)]  # fmt: skip
        subprocess.run(command, check=True)
    labels = folder / "labels.mcap"
    label_kitti(kitti, labels, LabelConfig(classes=VEHICLE_CLASSES), workers=workers)
    flow_cache(labels, folder / "flow.h5", FlowConfig(), workers=workers)
    validation = drive_names(*VALIDATION[1:3])
    for name, (_, first, drives, _) in TRAINING.items():
        split = {"train": drive_names(first, drives), "val": validation}
        (folder / f"split-{name}.json").write_text(json.dumps(split, indent=1))


def run(folder: Path, name: str, variant: str, training: str, changes: dict[str, Any]) -> None:
    split = str(folder / f"split-{training}.json")
    config = configure({"preset": "tiny", "variant": variant, "split_file": split}, changes)
    out = folder / "runs" / name
    started = time.time()
    result = train(folder / "labels.mcap", folder / "flow.h5", out, config, resume=(out / "state.pt").is_file())
    row = {
        "name": name, "variant": variant, "training": training, "set": changes,
        "best": None if result.best is None else dataclasses.asdict(result.best), "epochs": result.epochs_done,
        "minutes": round((time.time() - started) / 60, 1), "machine": machine(),
    }  # fmt: skip
    record(folder, row)


def main() -> None:
    parser, one, _ = study_commands(__doc__)
    one.add_argument("--variant", default="depth")
    one.add_argument("--train", choices=sorted(TRAINING), default="many", dest="training")
    args = parser.parse_args()
    if args.command == "data":
        make_data(args.folder, args.workers)
    else:
        run(args.folder, args.name, args.variant, args.training, parse_sets(args.set))


if __name__ == "__main__":
    main()
