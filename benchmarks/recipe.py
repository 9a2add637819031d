"""The measurements behind the `tiny` recipe: one training run per lever, scored on the same validation drives.

    python benchmarks/recipe.py data DIR                      # the benchmarks (about 15 minutes on 2 cores)
    python benchmarks/recipe.py run DIR NAME --variant depth --set epochs=12 --model lift_depth_bins=48
    python benchmarks/recipe.py run DIR NAME --train many --set epochs=12 --set dice_weight=1.0
    python benchmarks/recipe.py run DIR NAME --model input_size=320,192

`data` makes, with `bevmod synth` at 621x188 (Velodyne scans included), label
(vehicles, with depth) and flow (the defaults):

- the validation drives, 57-64 of seed 100 (8 x 20 frames), on which every run
  chooses its best epoch and threshold and is compared here;
- training set `long`: drives 1-56 of seed 100, 20 frames each (1,064 samples);
- training set `many`: drives 101-313 of seed 300, 6 frames each (1,065 samples):
  about the same number of samples from four times the scenes.

`run` trains the `tiny` preset of a variant on one training set with fields of
`TrainConfig` (`--set`) and of its `ModelConfig` (`--model`) changed, then
appends a line to DIR/results.jsonl: the lever, the best epoch, the validation
moving IoU at its threshold, minutes and load. The README's ablation table
comes from these lines. The reproduction's test drives (another seed) are
never used here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_synth.config import DATE
from bevmod_train import TrainConfig, preset, train

VALIDATION = (100, 57, 8, 20)  # seed, first drive, drives, frames
TRAINING = {"long": (100, 1, 56, 20), "many": (300, 101, 213, 6)}
SIZE = "621x188"


def drive_names(first: int, count: int) -> list[str]:
    return [f"{DATE}_drive_{n:04d}_sync" for n in range(first, first + count)]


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


def parse_value(text: str) -> Any:
    """`12` -> 12, `1.0` -> 1.0, `320,192` -> (320, 192), `mean` -> "mean", `{"Van": 2}` -> {"Van": 2}."""
    if text.startswith("{"):
        return json.loads(text)
    if "," in text:
        return tuple(parse_value(part) for part in text.split(","))
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def pairs(items: list[str]) -> dict[str, Any]:
    return {key: parse_value(value) for key, value in (item.split("=", 1) for item in items)}


def run(folder: Path, name: str, variant: str, training: str, changes: dict[str, Any], model: dict[str, Any]) -> None:
    config = with_model(preset("tiny", variant, split_file=str(folder / f"split-{training}.json"), **changes), model)
    out = folder / "runs" / name
    started = time.time()
    summary = train(folder / "labels.mcap", folder / "flow.h5", out, config, resume=(out / "state.pt").is_file())
    row = {
        "name": name, "variant": variant, "training": training, "set": changes,
        "model": {k: str(v) for k, v in model.items()}, "best": summary["best"], "epochs": summary["epochs_done"],
        "minutes": round((time.time() - started) / 60, 1), "load": os.getloadavg()[0],
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
    }  # fmt: skip
    record(folder, row)


def with_model(config: TrainConfig, model: dict[str, Any]) -> TrainConfig:
    """``config`` with its ModelConfig fields in ``model`` changed (``grid_cell`` for the grid's cell)."""
    model = dict(model)
    if "grid_cell" in model:
        model["grid"] = BEVGrid(cell=model.pop("grid_cell"))
    return config.with_changes(model=dataclasses.replace(config.model, **model)) if model else config


def record(folder: Path, row: dict[str, Any]) -> None:
    """One run's line: appended to DIR/results.jsonl, where the README's tables come from, and printed."""
    with open(folder / "results.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row))


def commands(doc: str | None) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    """The recipe benchmarks' command line: `data DIR [--workers N]` and `run DIR NAME [--set FIELD=VALUE]...`;
    returns the parser and the `run` parser, for the benchmark's own options."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    subparsers = parser.add_subparsers(dest="command", required=True)
    data = subparsers.add_parser("data")
    data.add_argument("folder", type=Path)
    data.add_argument("--workers", type=int, default=2)
    one = subparsers.add_parser("run")
    one.add_argument("folder", type=Path)
    one.add_argument("name")
    one.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a TrainConfig field")
    one.add_argument("--model", action="append", default=[], metavar="FIELD=VALUE", help="a ModelConfig field")
    return parser, one


def main() -> None:
    parser, one = commands(__doc__)
    one.add_argument("--variant", default="depth")
    one.add_argument("--train", choices=sorted(TRAINING), default="many", dest="training")
    args = parser.parse_args()
    if args.command == "data":
        make_data(args.folder, args.workers)
    else:
        run(args.folder, args.name, args.variant, args.training, pairs(args.set), pairs(args.model))


if __name__ == "__main__":
    main()
