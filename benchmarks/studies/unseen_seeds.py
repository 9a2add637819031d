"""Runs on the demo's drives, judged on the drives of three seeds that no run trains or chooses anything on.

    python -m benchmarks.studies.unseen_seeds data DIR                       # about 10 minutes on 2 cores
    python -m benchmarks.studies.unseen_seeds run DIR depth-s0 --set variant=depth --set seed=0
    python -m benchmarks.studies.unseen_seeds run DIR depth-ego-s0 --set variant=depth --set model.ego_motion=true
    bevmod flow DIR/labels.mcap --out DIR/flow-raft.h5 --backend raft --weights raft-small.pth
    python -m benchmarks.studies.unseen_seeds run DIR depth-raft-s0 --flow flow-raft.h5
    python -m benchmarks.studies.unseen_seeds score DIR demo/runs/depth/best.pt    # a demo folder's checkpoint
    python -m benchmarks.studies.unseen_seeds collect DIR docs/results/unseen-seeds.json && python docs/render.py

`data` makes what `bevmod demo` trains and chooses on (`bevmod_pipeline.DEMO`:
its drives, seed, frames and size; vehicles labelled with depth; the default
flow) and, beside them in the same labels and flow files, 24 drives of each
of the seeds 5001, 5002 and 5003 (drives 401-424, 501-524, 601-624): scenes
that neither the demo nor any run here sees before it is judged.

`run` trains the demo's run (`tiny` preset, its epochs, its split, seed 0,
one thread, so that two runs side by side, one per core, give the weights
that one alone would) with the configuration fields that `--set` changes (as
`bevmod train --set`: `variant=flow`, `seed=1`, `model.ego_motion=true`),
on the flow of DIR/flow.h5 or of the cache that `--flow` names, then judges
its best.pt on the same flow. `score` judges any checkpoint, a `bevmod demo`
folder's included (its own labels and flow are not used). Judging is `bevmod
eval` on each seed's drives at the threshold and flip averaging that the
checkpoint's validation drives chose (fp32): a line per checkpoint in
DIR/results.jsonl with each seed's moving IoU, AP, mIoU and moving IoU per 10
m, and the minimum and mean over the seeds. `collect` makes of those lines the
result file that docs/experiments.md's table is rendered from.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any

from benchmarks.common import drive_names, machine, record, study_commands
from bevmod_core import __version__
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_eval import EvalConfig, evaluate
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_pipeline import DEMO
from bevmod_synth import SynthConfig, generate
from bevmod_synth.config import CAMERA_VELODYNE_FOV
from bevmod_train import configure, parse_sets, train

UNSEEN = {5001: drive_names(401, 24), 5002: drive_names(501, 24), 5003: drive_names(601, 24)}


def make_data(folder: Path, workers: int) -> None:
    kitti = folder / "kitti"
    made = [SynthConfig(drives=DEMO.drives, frames=DEMO.frames, seed=DEMO.seed, image_size=DEMO.image_size,
                        velodyne_fov=CAMERA_VELODYNE_FOV)]  # fmt: skip
    for seed, names in UNSEEN.items():
        first = int(names[0].split("_")[-2])
        made.append(SynthConfig(drives=len(names), frames=DEMO.frames, seed=seed, image_size=DEMO.image_size,
                                first_drive=first, velodyne_fov=CAMERA_VELODYNE_FOV))  # fmt: skip
    for config in made:
        generate(kitti, config, workers=workers)
    label_kitti(kitti, folder / "labels.mcap", LabelConfig(classes=VEHICLE_CLASSES), workers=workers)
    flow_cache(folder / "labels.mcap", folder / "flow.h5", FlowConfig(), workers=workers)
    split = {"train": drive_names(1, DEMO.drives - DEMO.val_drives),
             "val": drive_names(DEMO.drives - DEMO.val_drives + 1, DEMO.val_drives)}  # fmt: skip
    (folder / "split.json").write_text(json.dumps(split, indent=1))


def judge(folder: Path, checkpoint: Path, out: Path, flow: str = "flow.h5") -> dict[str, Any]:
    """Each unseen seed's figures for ``checkpoint``, and the minimum and mean moving IoU over the seeds."""
    per_seed = {}
    for seed, names in UNSEEN.items():
        config = EvalConfig(drives=tuple(names), precision="fp32", predictions=False, compare_precisions=(),
                            speed_iterations=2)  # fmt: skip
        evaluate([checkpoint], folder / "labels.mcap", folder / flow, out / f"seed-{seed}", config)
        (scored,) = json.loads((out / f"seed-{seed}" / "report.json").read_text())["checkpoints"].values()
        metrics = scored["metrics"]
        per_seed[str(seed)] = {
            "moving_iou": metrics["overall"]["moving_iou"],
            "moving_ap": metrics["pr_curves"]["moving"]["average_precision"],
            "miou": metrics["overall"]["mean_iou_moving_static"],
            "moving_iou_per_range": [r["moving_iou"] for r in metrics["per_range"].values()],
        }
    ious = [s["moving_iou"] for s in per_seed.values()]
    return {"seeds": per_seed, "min_moving_iou": min(ious), "mean_moving_iou": statistics.fmean(ious)}


def run(folder: Path, name: str, changes: dict[str, Any], flow: str) -> None:
    base = {"preset": "tiny", "variant": "depth", "epochs": DEMO.epochs, "split_file": str(folder / "split.json"),
            "seed": 0, "threads": 1, "workers": 1}  # fmt: skip
    config = configure(base, changes)
    out = folder / "runs" / name
    started = time.time()
    result = train(folder / "labels.mcap", folder / flow, out, config, resume=(out / "state.pt").is_file())
    minutes = (time.time() - started) / 60
    best = result.best
    precision = json.loads((out / "run.json").read_text())["precision"]
    with FlowCacheReader(folder / flow) as cache:
        backend = cache.config["backend"]
    record(folder, {"name": name, "variant": config.variant, "seed": config.seed, "set": changes, "flow": flow, "flow_backend": backend,
                    "ego_motion": config.model.ego_motion, "precision": precision, "train_minutes": round(minutes, 1),
                    "validation_moving_iou": None if best is None else best.moving_iou,
                    **judge(folder, out / "best.pt", out / "judged", flow), "machine": machine()})  # fmt: skip


def score(folder: Path, checkpoint: Path) -> None:
    out = folder / "scored" / checkpoint.parent.name
    record(folder, {"name": str(checkpoint), **judge(folder, checkpoint, out), "machine": machine()})


def collect(folder: Path, out: Path) -> None:
    """DIR/results.jsonl as the result file that docs/renderers/unseen_seeds.py renders."""
    rows = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]
    # platform | CPU (flags) | CPUs | load | libraries: the CPU and its cores name the machine
    machines = sorted({" of ".join(row["machine"].split(" | ")[2:0:-1]) for row in rows})
    made = {"about": __doc__.splitlines()[0], "command": "python -m benchmarks.studies.unseen_seeds",
            "version": __version__, "date": time.strftime("%Y-%m-%d"), "machines": machines,
            "seeds": list(UNSEEN), "drives_per_seed": len(UNSEEN[5001]), "frames": DEMO.frames, "rows": rows}  # fmt: skip
    out.write_text(json.dumps(made, indent=1) + "\n")


def main() -> None:
    parser, one, commands = study_commands(__doc__)
    one.add_argument("--flow", default="flow.h5", help="the flow cache in DIR that the run trains and is judged on")
    scored = commands.add_parser("score")
    scored.add_argument("folder", type=Path)
    scored.add_argument("checkpoints", type=Path, nargs="+")
    collected = commands.add_parser("collect")
    collected.add_argument("folder", type=Path)
    collected.add_argument("out", type=Path, help="e.g. docs/results/unseen-seeds.json")
    args = parser.parse_args()
    if args.command == "data":
        make_data(args.folder, args.workers)
    elif args.command == "run":
        run(args.folder, args.name, parse_sets(args.set), args.flow)
    elif args.command == "score":
        for checkpoint in args.checkpoints:
            score(args.folder, checkpoint)
    else:
        collect(args.folder, args.out)


if __name__ == "__main__":
    main()
