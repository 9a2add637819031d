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
from functools import partial
from pathlib import Path
from typing import Any

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.pool import Jobs, run_jobs
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.workers import usable_cpus
from bevmod_eval import EvalConfig, Report, evaluate
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import LabelConfig, label_kitti
from bevmod_model.runtime import choose_device
from bevmod_synth import GROUND_TRUTH, SynthConfig, generate
from bevmod_synth.config import CAMERA_VELODYNE_FOV, DATE
from bevmod_synth.generate import drive_name
from bevmod_train import VARIANTS, configure, train
from bevmod_train.progress import show_status

CHAIN_FILE = "chain.json"


CHAIN_OWNED = ("preset", "variant", "split_file", "val_drives")  # training fields the chain sets for every run
TEST_SEED_OFFSET = 1000  # the test drives' seed is the chain's plus this: scenes no training or choice saw


@dataclass(frozen=True)
class ChainConfig:
    """One run of the chain: three sets of drives, split by drive, never by frame.

    ``drives`` drives of ``seed``: the last ``val_drives`` of them are the
    validation split (each run's best epoch and decision threshold are chosen
    there), the others train. ``test_drives`` more drives, of another seed
    (``seed + TEST_SEED_OFFSET``), are scored for the tables: no training and
    no choice of settings ever saw them.
    """

    drives: int = 4
    val_drives: int = 1
    test_drives: int = 1
    frames: int = 40
    image_size: tuple[int, int] = (621, 188)  # half of KITTI's 1242x375: synthetic rendering is the slow part
    seed: int = 0
    variants: tuple[str, ...] = ("depth", "front")  # bevmod_train variants, one training run each
    preset: str = "tiny"  # bevmod_train preset: "tiny" (CPU minutes) or "paper" (the paper's settings, a GPU)
    epochs: int | None = None  # None: the preset's
    patience: int | None = None  # None: the preset's
    batch_size: int | None = None  # None: the preset's
    flow_backend: str | None = None  # None: bevmod_flow's measured default
    device: str = "auto"
    workers: int = 2  # processes for synthesis, labelling, flow and preparing samples
    # Training runs side by side on a CPU, each on its share of the cores for its whole run (0: one per core, at most
    # one per variant; runs left over train after them on the cores shared among fewer); on a GPU one at a time.
    # Runs side by side train more samples per minute than one run on every core (benchmarks/studies/side_by_side.py),
    # but the runs are another draw: torch's results change in their last bits with the number of threads, and the
    # weights with them. 1 keeps each run on every core.
    train_jobs: int = 1
    speed_iterations: int = 10  # timed runs per batch size for the fps figures
    # Training configuration fields over every run's preset (`bevmod_train.configure` layers: {"lr": 2e-3,
    # "model": {"encoder_width": 32}}); the chain names each run's preset, variant and split itself.
    train_settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "variants", tuple(self.variants))
        object.__setattr__(self, "image_size", tuple(self.image_size))
        if not 1 <= self.val_drives < self.drives or self.test_drives < 1:
            raise ConfigError(
                f"need 1 <= validation drives < drives and at least one test drive, got {self.val_drives} of "
                f"{self.drives} and {self.test_drives}"
            )
        if self.train_jobs < 0:
            raise ConfigError(f"train_jobs must be >= 0 (0: one per CPU core), got {self.train_jobs}")
        owned = sorted(set(self.train_settings) & set(CHAIN_OWNED))
        if owned:
            raise ConfigError(
                f"the chain sets {', '.join(owned)} of each run itself",
                hint="--preset and the chain's own options choose them; drop them from --config / --set",
            )
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown or not self.variants:
            raise ConfigError(f"unknown or no variants {unknown}", hint=f"variants: {', '.join(VARIANTS)}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def train(self) -> tuple[str, ...]:
        return tuple(drive_name(n) for n in range(1, self.drives - self.val_drives + 1))

    @property
    def validation(self) -> tuple[str, ...]:
        return tuple(drive_name(n) for n in range(self.drives - self.val_drives + 1, self.drives + 1))

    @property
    def test(self) -> tuple[str, ...]:
        return tuple(drive_name(n) for n in range(self.drives + 1, self.drives + self.test_drives + 1))


# Many short drives rather than few long ones: scenes, not frames, are what the models lack. A drive costs about a
# second to make, label and flow, and a training step costs the same per sample whether it saw it before or not, so
# the training minutes go to more scenes seen fewer times (docs/experiments.md, "Scenes or epochs"). Sized to the
# minutes they promise on 2 CPU cores: under 15 for the demo, under 60 for the reproduction. Both validate on enough
# drives that the decision threshold chosen there holds on others (docs/experiments.md, "The validation drives"), and
# train one run per core (more samples per minute than one run on every core).
DEMO = ChainConfig(drives=320, val_drives=32, test_drives=32, frames=8, epochs=4, train_jobs=0)
REPRODUCTION = ChainConfig(
    drives=648,
    val_drives=48,
    test_drives=24,
    frames=8,
    seed=2021,
    variants=("depth", "lift", "flow", "rgb_prev", "front"),  # recommended, its depth ablation, the paper's three
    epochs=5,  # every run's best epoch is its last: as many as the hour holds on 2 CPU cores
    train_jobs=0,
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

    # The Velodyne records the part of its turn camera 2 sees: all that the depth labels use, at a third of the cost.
    synth_configs = [
        SynthConfig(drives=config.drives, frames=config.frames, seed=config.seed, image_size=config.image_size,
                    velodyne_fov=CAMERA_VELODYNE_FOV),
        SynthConfig(drives=config.test_drives, frames=config.frames, seed=config.seed + TEST_SEED_OFFSET,
                    image_size=config.image_size, first_drive=config.drives + 1, velodyne_fov=CAMERA_VELODYNE_FOV),
    ]  # fmt: skip
    all_drives = (*config.train, *config.validation, *config.test)
    if all((kitti / DATE / name / GROUND_TRUTH).is_file() for name in all_drives):
        steps.append(f"synth: kept {len(all_drives)} drives in {kitti}")
    else:
        for synth in synth_configs:
            generate(kitti, synth, progress, workers=max(1, config.workers))
        steps.append(
            f"synth: {config.drives} drives (seed {config.seed}) and {config.test_drives} test drives (seed "
            f"{config.seed + TEST_SEED_OFFSET}) x {config.frames} frames at {config.image_size} in {kitti}"
        )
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

    split = out_dir / "split.json"
    if not split.is_file():
        with atomic_path(split) as tmp:
            tmp.write_text(json.dumps({"train": list(config.train), "val": list(config.validation)}, indent=1))
    runs = {variant: out_dir / "runs" / variant for variant in config.variants}
    trained = Jobs(lambda number: runs[config.variants[number]], doing="training", noun="run",
                   hint="the machine may be out of memory: run the same command again, each run resumes after its "
                   "last finished epoch")  # fmt: skip
    for numbers, side_by_side, threads in _train_plan(config, usable_cpus()):
        if threads:  # a plan of runs side by side: say which share of the cores each run has
            names = ", ".join(config.variants[n] for n in numbers)
            together = " side by side, each" if side_by_side > 1 else ""
            progress.log(f"training {names}{together} on {threads} of the {usable_cpus()} CPU cores")
        job = partial(_train_job, labels, flow, split, out_dir, config, threads)
        steps += run_jobs(job, numbers, side_by_side, progress, trained)
    progress.advance("chain", len(runs))

    # Scored on the test drives only: another seed, never trained or chosen on.
    eval_config = EvalConfig(drives=config.test, device=config.device, speed_iterations=config.speed_iterations)
    report = evaluate([runs[v] / "best.pt" for v in config.variants], labels, flow, out_dir / "report", eval_config,
                      progress)  # fmt: skip
    steps.append(f"eval: {report.meta.frames.evaluated} frames of the test drives, report in {out_dir / 'report'}")
    progress.advance("chain")
    _write_index(out_dir, config, runs)
    return ChainResult(out_dir, labels, flow, runs, report, steps)


# Settings of speed: a folder is continued whatever they were when it was started (a run resumed on other threads
# may end otherwise in its last bits, as `bevmod train --resume` allows).
SPEED_ONLY = ("workers", "train_jobs")


def _claim(out_dir: Path, config: ChainConfig) -> None:
    """Record the chain's configuration in the folder; refuse to continue a folder made with another."""
    path = out_dir / CHAIN_FILE
    if path.is_file():
        found = json.loads(path.read_text())
        wanted = json.loads(json.dumps(config.to_dict()))
        defaults = json.loads(json.dumps(ChainConfig().to_dict()))  # for fields newer than the folder
        changed = sorted(
            k
            for k in found.keys() | wanted.keys()
            if k not in SPEED_ONLY and found.get(k, defaults.get(k)) != wanted.get(k)
        )
        if changed:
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


def _train_plan(config: ChainConfig, cpus: int) -> list[tuple[list[int], int, int]]:
    """The training runs as groups of (run numbers, runs side by side, each one's threads; 0: the trainer's default).

    One at a time on a GPU or with ``train_jobs`` 1. Otherwise ``train_jobs`` (0: one per core) side by side, the
    cores shared evenly; the runs left over when they do not divide evenly train after those, on the cores shared
    among fewer (the reproduction's fifth run alone on every core rather than on one beside an idle one). A run's
    threads follow from this plan alone, never from which run ends first: another thread count is another draw.
    """
    numbers = list(range(len(config.variants)))
    if choose_device(config.device).type != "cpu":
        return [(numbers, 1, 0)]
    jobs = min(config.train_jobs or cpus, len(numbers))
    if jobs == 1:
        return [(numbers, 1, 0)]
    full = len(numbers) - len(numbers) % jobs
    groups = [numbers[:full], numbers[full:]]
    return [(group, min(jobs, len(group)), max(1, cpus // min(jobs, len(group)))) for group in groups if group]


@dataclass(frozen=True)
class _RunProgress:
    """A training run's progress beside the others': its bars and lines named after its variant."""

    progress: Progress
    variant: str

    def start(self, key: str, description: str, total: int | None) -> None:
        self.progress.start(f"{self.variant}/{key}", f"{self.variant}: {description}", total)

    def advance(self, key: str, steps: int = 1) -> None:
        self.progress.advance(f"{self.variant}/{key}", steps)

    def status(self, key: str, text: str) -> None:
        show_status(self.progress, f"{self.variant}/{key}", text)

    def log(self, message: str) -> None:
        self.progress.log(f"{self.variant}: {message}")


def _train_job(labels: Path, flow: Path, split: Path, out_dir: Path, config: ChainConfig, threads: int, number: int,
               progress: Progress) -> str:  # fmt: skip
    """Train (or continue) ``config.variants[number]`` in its run folder, a `bevmod_core.pool` job; its step line."""
    variant = config.variants[number]
    run_dir = out_dir / "runs" / variant
    overrides: dict[str, Any] = {"split_file": str(split), "seed": config.seed, "device": config.device,
                                 "workers": config.workers, "threads": threads}  # fmt: skip
    for name in ("epochs", "batch_size", "patience"):
        if getattr(config, name) is not None:
            overrides[name] = getattr(config, name)
    train_config = configure({"preset": config.preset, "variant": variant}, overrides, config.train_settings)
    resume = (run_dir / "state.pt").is_file()
    if run_dir.exists() and not resume:
        shutil.rmtree(run_dir)  # stopped before its first epoch ended: nothing to keep
    result = train(labels, flow, run_dir, train_config, _RunProgress(progress, variant), resume=resume)
    best = result.best
    return (f"train {variant}: {result.status}, {result.epochs_done} epochs"
            + ("" if best is None or best.moving_iou is None else f", best validation moving IoU "
               f"{100 * best.moving_iou:.1f} % (epoch {best.epoch}" + (", flip-averaged" if best.flip_average else "")
               + ")")
            + f", in {run_dir}")  # fmt: skip


INDEX = """# What is in this folder

Made by `bevmod` ({command}); the configuration is in `chain.json`.

| file | what it is | open it with |
|---|---|---|
| `kitti/` | synthetic drives in the KITTI raw layout, with `ground_truth.json` per drive | `bevmod info kitti`, pykitti, any image viewer |
| `labels.mcap` | frames, ego poses, 3D boxes (moving red, static blue), BEV and front-view labels | Foxglove (open the file), `bevmod info labels.mcap` |
| `flow.h5` | optical flow of every frame with a predecessor | `bevmod info flow.h5`, h5py |
| `split.json` | the training and validation drives (the test drives are in neither) | any JSON reader |
{runs}| `report/report.md` | the comparison table, per-range and per-class scores, figures | any Markdown viewer |
| `report/report.json` | every figure of the report, with its provenance | any JSON reader |
| `report/predictions.mcap` | predicted BEV layers on the labels' timestamps | Foxglove, beside `labels.mcap` |

Training drives: {train}. Validation drives (best epoch, decision threshold, flip averaging): {validation}. Test drives (another
seed; the report scores these only): {test}.
"""


def _span(drives: tuple[str, ...]) -> str:
    """A run of consecutive drive names as its first and last (the chain numbers its drives without gaps)."""
    if len(drives) == 1:
        return f"`{drives[0]}`"
    return f"{len(drives)} drives, `{drives[0]}` to `{drives[-1]}`"


def _write_index(out_dir: Path, config: ChainConfig, runs: dict[str, Path]) -> None:
    rows = "".join(
        f"| `runs/{v}/` | training run of variant `{v}`: `best.pt`, `last.pt`, `metrics.csv`, `curves.png`, `log.txt` "
        f"| `bevmod info runs/{v}/best.pt`, an image viewer for the curves |\n"
        for v in runs
    )
    command = "bevmod demo" if config == DEMO else "bevmod reproduce" if config == REPRODUCTION else "bevmod_pipeline"
    text = INDEX.format(command=command, runs=rows, train=_span(config.train), validation=_span(config.validation),
                        test=_span(config.test))  # fmt: skip
    with atomic_path(out_dir / "INDEX.md") as tmp:
        tmp.write_text(text)
