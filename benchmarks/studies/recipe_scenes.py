"""The same training minutes spent on more scenes: drives x epochs at a fixed number of sample-steps.

    python -m benchmarks.studies.recipe_scenes data DIR                         # about 10 minutes on 2 cores
    python -m benchmarks.studies.recipe_scenes run DIR base --drives 72         # 16 epochs, the old demo's budget
    python -m benchmarks.studies.recipe_scenes run DIR scenes2x --drives 144 --set epochs=8
    python -m benchmarks.studies.recipe_scenes run DIR scenes4x --drives 288 --set epochs=4

`data` makes, with `bevmod synth` at 621x188 (8 frames a drive, Velodyne
scans), label (vehicles, with depth) and flow (the defaults):

- a pool of 288 training drives of seed 7 (drives 1-144 and 185-328); a run
  trains on the first ``--drives`` of them;
- the validation drives 145-152 of seed 7, on which each run chooses its best
  epoch and decision threshold;
- the scored drives 153-184 of seed 1007 (224 frames): no run trains on them or
  chooses anything on them. They are neither the demo's (seed 1000) nor the
  reproduction's (seed 3021) test drives.

`run` trains the `tiny` preset of `depth` (seed 0, 16 epochs unless `--set
epochs=N`) with configuration fields changed by `--set` (as `bevmod train
--set`: `--set model.lift_pooling=mean`), scores its best.pt
on the scored drives with `bevmod eval`, and appends a line to
DIR/results.jsonl and prints it: the validation figure, the scored drives'
moving IoU, AP, mIoU and moving IoU per 10 m, minutes, the machine.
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
from bevmod_eval import EvalConfig, evaluate
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_train import configure, parse_sets, train

SEED, SCORED_SEED = 7, 1007
POOL = drive_names(1, 144) + drive_names(185, 144)
VALIDATION = drive_names(145, 8)
SCORED = drive_names(153, 32)


def make_data(folder: Path, workers: int) -> None:
    kitti = folder / "kitti"
    for seed, first, drives in ((SEED, 1, 152), (SCORED_SEED, 153, 32), (SEED, 185, 144)):
        command = ["bevmod", "synth", str(kitti), "--drives", str(drives), "--frames", "8", "--seed", str(seed),
                   "--first-drive", str(first), "--size", "621x188", "--workers", str(workers)]  # fmt: skip
        subprocess.run(command, check=True)
    label_kitti(kitti, folder / "labels.mcap", LabelConfig(classes=VEHICLE_CLASSES), workers=workers)
    flow_cache(folder / "labels.mcap", folder / "flow.h5", FlowConfig(), workers=workers)


def run(folder: Path, name: str, drives: int, changes: dict[str, Any]) -> None:
    split = folder / f"split-{drives}.json"
    split.write_text(json.dumps({"train": POOL[:drives], "val": VALIDATION}, indent=1))
    base = {"preset": "tiny", "variant": "depth", "split_file": str(split), "epochs": 16, "seed": 0}
    config = configure(base, changes)
    labels, flow, out = folder / "labels.mcap", folder / "flow.h5", folder / "runs" / name
    started = time.time()
    result = train(labels, flow, out, config, resume=(out / "state.pt").is_file())
    minutes = (time.time() - started) / 60
    eval_config = EvalConfig(drives=tuple(SCORED), predictions=False, compare_precisions=(), speed_iterations=2)
    evaluate([out / "best.pt"], labels, flow, out / "scored", eval_config)
    (scored,) = json.loads((out / "scored" / "report.json").read_text())["checkpoints"].values()
    metrics = scored["metrics"]
    row = {
        "name": name, "drives": drives, "set": changes, "train_minutes": round(minutes, 1),
        "best": None if result.best is None else dataclasses.asdict(result.best),
        "scored": {
            "moving_iou": metrics["overall"]["moving_iou"],
            "moving_ap": metrics["pr_curves"]["moving"]["average_precision"],
            "miou": metrics["overall"]["mean_iou_moving_static"],
            "moving_iou_per_range": [r["moving_iou"] for r in metrics["per_range"].values()],
            "threshold": scored["threshold"],
        },
        "machine": machine(),
    }  # fmt: skip
    record(folder, row)


def main() -> None:
    parser, one, _ = study_commands(__doc__)
    one.add_argument("--drives", type=int, choices=range(1, len(POOL) + 1), metavar=f"1..{len(POOL)}", default=72)
    args = parser.parse_args()
    if args.command == "data":
        make_data(args.folder, args.workers)
    else:
        run(args.folder, args.name, args.drives, parse_sets(args.set))


if __name__ == "__main__":
    main()
