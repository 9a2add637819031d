"""One lever on the demo's data: its `depth` run with one change, scored on drives made for judging levers.

    python -m benchmarks.studies.lever_on_demo demo/ judging/ levers/ c110 0 enet_c=1.10
    python -m benchmarks.studies.lever_on_demo demo/ judging/ levers/ base 0 enet_c=1.02
    python -m benchmarks.studies.lever_on_demo demo/ judging/ levers/ wide 1 "model.decoder_widths=[128, 64, 32, 32, 16]"

DEMO is a `bevmod demo` folder (its labels, flow and split); JUDGING a folder
of drives no run trains or chooses anything on, made with `bevmod synth
judging/kitti --drives 32 --frames 8 --seed 2500 --size 621x188 --first-drive
401`, `bevmod label judging/kitti --out judging/labels.mcap` and `bevmod flow
judging/labels.mcap --out judging/flow.h5`. The run is the demo's `depth` run
(`preset("tiny", "depth", epochs=4)`, its split, seed SEED) with each
FIELD=VALUE changed (as `bevmod train --set` takes them), on one thread so that two run side by side, one
per core, and their weights do not depend on the load. It is trained into
OUT/NAME-sSEED and its best.pt scored by `bevmod eval` on every judging drive
(at its threshold and flip averaging as its validation drives chose them,
fp32), the report in OUT/NAME-sSEED/judging/; the line printed is what the
lever table of docs/experiments.md holds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.common import machine
from bevmod_eval import EvalConfig, evaluate
from bevmod_train import configure, parse_sets, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo", type=Path)
    parser.add_argument("judging", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("name")
    parser.add_argument("seed", type=int)
    parser.add_argument("changes", nargs="*", metavar="FIELD=VALUE")
    args = parser.parse_args()
    demo_run = {"preset": "tiny", "variant": "depth", "epochs": 4, "split_file": str(args.demo / "split.json"),
                "seed": args.seed, "threads": 1, "workers": 1}  # fmt: skip
    config = configure(demo_run, parse_sets(args.changes))
    run = args.out / f"{args.name}-s{args.seed}"
    print(machine())
    result = train(args.demo / "labels.mcap", args.demo / "flow.h5", run, config)
    judging = EvalConfig(drives=("*",), precision="fp32", speed_iterations=2)
    report = evaluate([run / "best.pt"], args.judging / "labels.mcap", args.judging / "flow.h5", run / "judging",
                      judging)  # fmt: skip
    row = report.comparison[0]
    figures = (None if result.best is None else result.best.moving_iou, row.moving_iou, row.moving_ap, row.moving_precision,
               row.moving_recall, row.mean_iou_moving_static)  # fmt: skip
    shown = " | ".join("undefined" if f is None else f"{100 * f:.1f}" for f in figures)
    print(f"| {args.name} | {args.seed} | {shown} | {row.threshold:.2f} |")


if __name__ == "__main__":
    main()
