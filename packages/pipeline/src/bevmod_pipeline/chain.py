"""The whole chain on synthetic drives: synth -> label -> flow -> train (one run per variant) -> eval.

`DEMO` is what a new user runs first (minutes on 2 CPU cores); `REPRODUCTION`
is the paper's comparison (Table 2, Table 3) on a larger synthetic benchmark
with held-out drives. Every step leaves its artifact in the output folder and
a rerun continues where the last one stopped: finished artifacts are kept,
the flow cache completes its missing frames, a training run resumes.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.progress import NullProgress, Progress
from bevmod_eval import EvalConfig, Report, evaluate
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_synth import GROUND_TRUTH, SynthConfig, generate
from bevmod_synth.config import DATE
from bevmod_synth.generate import drive_name
from bevmod_train import VARIANTS, preset, train

CHAIN_FILE = "chain.json"


@dataclass(frozen=True)
class ChainConfig:
    """One run of the chain. The last ``val_drives`` drives are held out (the split is by drive, never by frame)."""

    drives: int = 4
    val_drives: int = 1
    frames: int = 40
    image_size: tuple[int, int] = (621, 188)  # half of KITTI's 1242x375: synthetic rendering is the slow part
    seed: int = 0
    variants: tuple[str, ...] = ("flow", "front")  # bevmod_train variants, one training run each
    preset: str = "tiny"  # bevmod_train preset: "tiny" (CPU minutes) or "paper" (the paper's settings, a GPU)
    epochs: int | None = None  # None: the preset's
    batch_size: int | None = None  # None: the preset's
    flow_backend: str | None = None  # None: bevmod_flow's measured default
    device: str = "auto"
    workers: int = 2  # processes for labelling and flow, data-loader workers for training
    speed_iterations: int = 10  # timed runs per batch size for the fps figures

    def __post_init__(self) -> None:
        object.__setattr__(self, "variants", tuple(self.variants))
        object.__setattr__(self, "image_size", tuple(self.image_size))
        if not 1 <= self.val_drives < self.drives:
            raise ConfigError(f"need 1 <= validation drives < drives, got {self.val_drives} of {self.drives}")
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown or not self.variants:
            raise ConfigError(f"unknown or no variants {unknown}", hint=f"variants: {', '.join(VARIANTS)}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def held_out(self) -> tuple[str, ...]:
        first = self.drives - self.val_drives + 1
        return tuple(drive_name(n) for n in range(first, self.drives + 1))


DEMO = ChainConfig()
# The reproduction study: 18 minutes on 2 CPU cores (measured, README); scale it by configuration
# (more drives and frames, image_size 1242x375, preset "paper") on a GPU.
REPRODUCTION = ChainConfig(
    drives=16,
    val_drives=4,
    frames=50,
    seed=2021,
    variants=("flow", "rgb_prev", "front", "ipm"),
    epochs=6,
)


@dataclass
class ChainResult:
    out_dir: Path
    labels: Path
    flow: Path
    runs: dict[str, Path]  # variant -> run folder
    report: Report
    steps: list[str] = field(default_factory=list)  # one line per step: what it did


def run_chain(out_dir: str | Path, config: ChainConfig = DEMO, progress: Progress | None = None) -> ChainResult:
    """Run (or continue) the chain into ``out_dir``; return where everything is and the evaluation report."""
    out_dir, progress = Path(out_dir), progress or NullProgress()
    _claim(out_dir, config)
    kitti, labels, flow = out_dir / "kitti", out_dir / "labels.mcap", out_dir / "flow.h5"
    steps: list[str] = []
    progress.start("chain", "chain", 4 + len(config.variants))

    synth = SynthConfig(drives=config.drives, frames=config.frames, seed=config.seed, image_size=config.image_size,
                        write_velodyne=False)  # fmt: skip
    if all((kitti / DATE / drive_name(n) / GROUND_TRUTH).is_file() for n in range(1, config.drives + 1)):
        steps.append(f"synth: kept {config.drives} drives in {kitti}")
    else:
        generate(kitti, synth, progress, overwrite=True)
        steps.append(f"synth: wrote {config.drives} drives x {config.frames} frames at {synth.image_size} to {kitti}")
    progress.advance("chain")

    if labels.is_file():
        steps.append(f"label: kept {labels}")
    else:
        # Vehicles only, as the paper trains: then the front-view maps (the IPM baseline's targets) hold the same
        # classes as the BEV targets, and every variant learns and is scored on the same objects.
        vehicles = LabelConfig(classes=VEHICLE_CLASSES)
        summary = label_kitti(kitti, labels, vehicles, workers=max(1, config.workers), progress=progress)
        steps.append(f"label: {summary.frames} frames of {len(summary.drives)} drives to {labels}")
    progress.advance("chain")

    flow_config = FlowConfig() if config.flow_backend is None else FlowConfig(backend=config.flow_backend)
    cached = flow_cache(labels, flow, flow_config, workers=max(1, config.workers), progress=progress)
    steps.append(f"flow: {cached.computed} fields computed, {cached.reused} kept ({cached.backend}) in {flow}")
    progress.advance("chain")

    runs = {}
    for variant in config.variants:
        run_dir = out_dir / "runs" / variant
        steps.append(_train_variant(labels, flow, run_dir, variant, config, progress))
        runs[variant] = run_dir
        progress.advance("chain")

    # Scored on the checkpoints' own validation drives: the held-out ones.
    eval_config = EvalConfig(device=config.device, speed_iterations=config.speed_iterations)
    report = evaluate([runs[v] / "best.pt" for v in config.variants], labels, flow, out_dir / "report", eval_config,
                      progress)  # fmt: skip
    steps.append(f"eval: {report.meta.frames.evaluated} held-out frames, report in {out_dir / 'report'}")
    progress.advance("chain")
    _write_index(out_dir, config, runs)
    return ChainResult(out_dir, labels, flow, runs, report, steps)


def _claim(out_dir: Path, config: ChainConfig) -> None:
    """Record the chain's configuration in the folder; refuse to continue a folder made with another."""
    path = out_dir / CHAIN_FILE
    if path.is_file():
        found = json.loads(path.read_text())
        if found != json.loads(json.dumps(config.to_dict())):
            changed = sorted(
                k for k in found.keys() | config.to_dict().keys() if found.get(k) != config.to_dict().get(k)
            )
            raise StaleArtifactError(
                f"this folder holds a chain made with another configuration (changed: {', '.join(changed)})",
                out_dir,
                hint="choose another output folder, or remove this one",
            )
        return
    if out_dir.exists() and any(out_dir.iterdir()):
        raise StaleArtifactError("output folder exists and is not a bevmod chain folder", out_dir,
                                 hint="choose a new or empty folder")  # fmt: skip
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(config.to_dict(), indent=2))


def _train_variant(
    labels: Path, flow: Path, run_dir: Path, variant: str, config: ChainConfig, progress: Progress
) -> str:
    overrides: dict[str, Any] = {"val_drives": config.held_out, "seed": config.seed, "device": config.device,
                                 "workers": config.workers}  # fmt: skip
    if config.epochs is not None:
        overrides["epochs"] = config.epochs
    if config.batch_size is not None:
        overrides["batch_size"] = config.batch_size
    train_config = preset(config.preset, variant, **overrides)
    resume = (run_dir / "state.pt").is_file()
    if run_dir.exists() and not resume:
        shutil.rmtree(run_dir)  # stopped before its first epoch ended: nothing to keep
    summary = train(labels, flow, run_dir, train_config, progress, resume=resume)
    best = summary["best"] or {}
    iou = best.get("val_moving_iou")
    return (f"train {variant}: {summary['status']}, {summary['epochs_done']} epochs"
            + ("" if iou is None else f", best validation moving IoU {100 * iou:.1f} %") + f", in {run_dir}")  # fmt: skip


INDEX = """# What is in this folder

Made by `bevmod` ({command}); the configuration is in `chain.json`.

| file | what it is | open it with |
|---|---|---|
| `kitti/` | synthetic drives in the KITTI raw layout, with `ground_truth.json` per drive | `bevmod info kitti`, pykitti, any image viewer |
| `labels.mcap` | frames, ego poses, 3D boxes (moving red, static blue), BEV and front-view labels | Foxglove (open the file), `bevmod info labels.mcap` |
| `flow.h5` | optical flow of every frame with a predecessor | `bevmod info flow.h5`, h5py |
{runs}| `report/report.md` | the comparison table, per-range and per-class scores, figures | any Markdown viewer |
| `report/report.json` | every figure of the report, with its provenance | any JSON reader |
| `report/predictions.mcap` | predicted BEV layers on the labels' timestamps | Foxglove, beside `labels.mcap` |

Held-out (validation) drives: {held_out}.
"""


def _write_index(out_dir: Path, config: ChainConfig, runs: dict[str, Path]) -> None:
    rows = "".join(
        f"| `runs/{v}/` | training run of variant `{v}`: `best.pt`, `last.pt`, `metrics.csv`, `curves.png`, `log.txt` "
        f"| `bevmod info runs/{v}/best.pt`, an image viewer for the curves |\n"
        for v in runs
    )
    command = "bevmod demo" if config == DEMO else "bevmod reproduce" if config == REPRODUCTION else "bevmod_pipeline"
    text = INDEX.format(command=command, runs=rows, held_out=", ".join(config.held_out))
    with atomic_path(out_dir / "INDEX.md") as tmp:
        tmp.write_text(text)
