"""`evaluate`: checkpoints scored on the same frames of a labels MCAP, written as a report.

The steps, in order: open and cross-check the inputs (checkpoints, labels,
flow cache); choose the frames; one pass over them, every checkpoint on every
frame (the train package's `FrameDataset` makes the inputs, as in training),
scoring BEV predictions against the ground truth and writing predictions.mcap;
the shown frames; speed; figures; report.json and report.md.

A front-view checkpoint (head "front") predicts in the image plane; its
probabilities are projected into BEV by `bevmod_model.ipm.warp_to_bev` with
the checkpoint's camera height and pitch (the paper's IPM baseline), then
scored by the same code as the others.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fnmatch
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import OBJECT_TYPES, VEHICLE_CLASSES
from bevmod_core.kitti.calib import scale_projection
from bevmod_core.labels import LabelsReader
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, sha256_file, versions
from bevmod_eval import __version__
from bevmod_eval.figures import ShownFrame, choose_frames, pr_curves, qualitative_grid, range_bars, save_png
from bevmod_eval.metrics import BevMetrics
from bevmod_eval.predictions import PredictionsWriter, bev_topic
from bevmod_eval.report import HEADLINE, HEADLINE_WHY, PAPER, write_report
from bevmod_eval.speed import StageTimer, device_info, model_speed
from bevmod_flow import FlowConfig
from bevmod_flow.backends import flow_at_scale
from bevmod_model import Checkpoint, load_checkpoint
from bevmod_model.inputs import flow_tensor, rgb_tensor
from bevmod_model.ipm import warp_to_bev
from bevmod_train.config import VARIANTS, TrainConfig
from bevmod_train.data import FrameDataset, Sample, check_pair, usable_samples
from bevmod_train.transforms import GridResampler

CLASS_SETS = ("vehicles", "all")
# What the pipeline fps counts: flow from the previous frame, the input tensors, the network (and its sigmoid),
# the IPM projection of a front-view head, the decision on the host. Reading (decoding) a frame is reported apart:
# a camera delivers decoded frames.
PIPELINE_STAGES = ("flow", "inputs", "model", "ipm", "output")


@dataclass(frozen=True)
class EvalConfig:
    drives: str | None = None  # glob on drive names; None: the checkpoints' validation drives (else every drive)
    device: str = "auto"  # "auto" (CUDA when there is one), "cpu" or "cuda"
    batch_size: int = 8
    workers: int = 0  # data-loader worker processes
    classes: str = "vehicles"  # ground-truth classes scored: "vehicles" (Car, Van, Truck; the paper's) or "all"
    threshold: float = 0.5  # on each channel's sigmoid
    range_step: float = 10.0  # metres per forward bin (the paper's Table 3)
    pr_bins: int = 100
    shown_hard: int = 2
    shown_good: int = 2
    shown_min_gap: int = 10  # frames between shown frames of one drive
    speed_batch_sizes: tuple[int, ...] = (1, 16)
    speed_warmup: int = 3
    speed_iterations: int = 10
    pipeline_frames: int = 20  # consecutive frames timed through the whole pipeline (after speed_warmup frames)
    predictions: bool = True  # write predictions.mcap

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed_batch_sizes", tuple(self.speed_batch_sizes))
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"device {self.device!r} is not one of auto, cpu, cuda")
        if self.classes not in CLASS_SETS:
            raise ConfigError(f"classes {self.classes!r} is not one of {', '.join(CLASS_SETS)}")
        if self.batch_size < 1 or self.workers < 0 or not 0 < self.threshold < 1 or self.range_step <= 0:
            raise ConfigError(
                f"need batch size >= 1, workers >= 0, 0 < threshold < 1, range step > 0; got {self.batch_size}, "
                f"{self.workers}, {self.threshold}, {self.range_step}"
            )
        if min(self.speed_batch_sizes, default=0) < 1 or self.speed_iterations < 1 or self.pipeline_frames < 1:
            raise ConfigError("speed batch sizes, iterations and pipeline frames must be at least 1")
        if self.speed_warmup < 0:
            raise ConfigError(f"speed warm-up runs must be >= 0, got {self.speed_warmup}")

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "speed_batch_sizes": list(self.speed_batch_sizes)}


@dataclass
class Evaluated:
    """One checkpoint under evaluation: its network on the device, the configuration it trained with, its inputs."""

    name: str
    path: Path
    checkpoint: Checkpoint
    train_config: TrainConfig
    trained_on: dict[str, Any]  # the checkpoint's record of its training inputs and split ({} when it has none)
    notes: list[str] = field(default_factory=list)
    _dataset: FrameDataset | None = None  # set once the frames are chosen

    def prepare(self, labels: LabelsReader, flow: FlowCacheReader, samples: list[Sample]) -> None:
        """Make the network's inputs for the scored frames, as the train package makes them (no augmentation)."""
        self._dataset = FrameDataset(labels, flow, samples, self.train_config, augment=False)

    @property
    def dataset(self) -> FrameDataset:
        """The network's inputs on the scored frames, made by the train package as in training."""
        if self._dataset is None:
            raise RuntimeError("the frames to score are not chosen yet")
        return self._dataset

    @property
    def head(self) -> str:
        return self.checkpoint.config.head

    @property
    def variant(self) -> str:
        config = self.checkpoint.config
        motion = {"flow": "RGB + flow", "rgb_prev": "RGB + RGB(prev)", "none": "RGB"}[config.motion]
        view = "front view + IPM" if config.head == "front" else f"end-to-end BEV ({config.view_transform})"
        return f"{motion}, {view}"


@dataclass(frozen=True)
class Scope:
    """What every step of one evaluation shares: the open inputs, the checkpoints, the frames and how to score them."""

    labels: LabelsReader
    flow: FlowCacheReader
    evaluated: list[Evaluated]
    samples: list[Sample]
    selection: str  # how the frames were chosen, in words
    grid: BEVGrid  # the checkpoints' grid, on which everything is scored
    resample: GridResampler  # labels' grid -> the checkpoints' grid
    class_values: dict[str, int]  # scored class name -> class-layer value
    device: torch.device
    config: EvalConfig
    provenance: dict[str, Any]

    def ground_truth(self, drive: str, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(moving, static, class layer) of the scored classes on the checkpoints' grid."""
        bev = self.labels.bev(drive, frame)
        scored = np.isin(bev.class_id, list(self.class_values.values()))
        class_layer = np.zeros(self.grid.shape, np.uint8)
        for value in self.class_values.values():
            class_layer[self.resample(bev.class_id == value)] = value
        return self.resample(bev.moving & scored), self.resample(bev.static & scored), class_layer


def evaluate(
    checkpoints: Sequence[str | Path],
    labels_path: str | Path,
    flow_path: str | Path,
    out_dir: str | Path,
    config: EvalConfig | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Evaluate ``checkpoints`` on the labels and flow cache; write the report into ``out_dir``; return its dict."""
    config = config or EvalConfig()
    progress = progress or NullProgress()
    if not checkpoints:
        raise ConfigError("no checkpoint to evaluate")
    out_dir = Path(out_dir)
    device = _device(config.device)
    with LabelsReader(Path(labels_path)) as labels, FlowCacheReader(Path(flow_path)) as flow:
        check_pair(labels, flow)
        evaluated = _unique_names([_open_checkpoint(Path(p), labels, flow, device) for p in checkpoints])
        grid = _common_grid(evaluated)
        samples, selection = _choose_samples(labels, flow, evaluated, config)
        class_values = _class_values(labels, config)
        for item in evaluated:
            item.prepare(labels, flow, samples)
            if item.train_config.classes != config.classes:
                item.notes.append(f"trained on classes {item.train_config.classes!r}, scored on {config.classes!r}")
        provenance = make_provenance(
            "eval",
            config.to_dict(),
            {
                "labels_artifact_id": labels.artifact_id,
                "flow_artifact_id": flow.artifact_id,
                "checkpoints": {item.name: sha256_file(item.path) for item in evaluated},
            },
        )
        resample = GridResampler(labels.grid, grid)
        scope = Scope(
            labels, flow, evaluated, samples, selection, grid, resample, class_values, device, config, provenance
        )
        _forget_earlier_report(out_dir)
        scores = _score(scope, out_dir, progress)
        shown = {item.name: _shown_frames(scope, item, scores[item.name]) for item in evaluated}
        speed = {item.name: _speed(scope, item, progress) for item in evaluated}
        figures = _write_figures(scope, out_dir, scores, shown)
        report = _report(scope, scores, shown, speed, figures)
    write_report(out_dir, report)
    return report


# ---------------------------------------------------------------------------- inputs and their checks


def _forget_earlier_report(out_dir: Path) -> None:
    """report.json is written last, as the sign of a complete report: an earlier one goes before anything new."""
    for name in ("report.json", "report.md"):
        (out_dir / name).unlink(missing_ok=True)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda, but torch sees no CUDA device")
    return torch.device(name)


def _open_checkpoint(path: Path, labels: LabelsReader, flow: FlowCacheReader, device: torch.device) -> Evaluated:
    """Load a checkpoint and refuse it where its inputs cannot be those it was trained for."""
    checkpoint = load_checkpoint(path, map_location="cpu")
    checkpoint.model.to(device).eval()
    extra = checkpoint.extra
    if "train_config" in extra:
        train_config = TrainConfig.from_dict(extra["train_config"])
    else:  # a checkpoint saved by the model package alone: the variant its configuration is, no augmentation
        config = checkpoint.config
        variants = [
            name for name, fields in VARIANTS.items() if all(getattr(config, k) == v for k, v in fields.items())
        ]
        if not variants:
            raise ConfigError(
                f"its model (motion {config.motion!r}, head {config.head!r}, view transform "
                f"{config.view_transform!r}) is none of the train package's variants, whose inputs eval makes",
                path,
            )
        train_config = TrainConfig(preset="none", variant=variants[0], model=config, flip_probability=0.0)
    trained_on = {"inputs": extra.get("inputs", {}), "split": extra.get("split", {})}
    item = Evaluated(path.stem, path, checkpoint, train_config, trained_on)
    trained_labels = trained_on["inputs"].get("labels", {}).get("artifact_id")
    trained_flow = trained_on["inputs"].get("flow", {}).get("artifact_id")
    if trained_labels == labels.artifact_id:
        if checkpoint.config.motion == "flow" and trained_flow not in (None, flow.artifact_id):
            raise StaleArtifactError(
                f"checkpoint {path} was trained on flow cache {trained_flow} of these labels, and this one "
                f"({flow.artifact_id}) was computed with other settings ({flow.config['backend']}, scale {flow.scale:g})",
                flow.path,
                hint="evaluate with the flow cache the checkpoint was trained on",
            )
    elif trained_labels is None:
        item.notes.append("the checkpoint records no training inputs: its training drives are unknown")
    else:
        item.notes.append(
            f"trained on other labels (artifact {trained_labels}); the flow settings it trained with are not compared"
        )
    try:
        GridResampler(labels.grid, checkpoint.config.grid)
    except ConfigError as exc:
        raise ConfigError(
            f"checkpoint {path} predicts on a grid the labels cannot be scored on: {exc.message}", labels.path
        ) from None
    return item


def _unique_names(evaluated: list[Evaluated]) -> list[Evaluated]:
    """Names for tables, files and topics: ``<run folder>-<file stem>``, numbered where two are the same."""
    seen: dict[str, int] = {}
    for item in evaluated:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{item.path.resolve().parent.name}-{item.path.stem}").strip("_")
        seen[base] = seen.get(base, 0) + 1
        item.name = base if seen[base] == 1 else f"{base}-{seen[base]}"
    return evaluated


def _common_grid(evaluated: list[Evaluated]) -> BEVGrid:
    grids = {item.checkpoint.config.grid for item in evaluated}
    if len(grids) > 1:
        listed = "; ".join(f"{item.path}: {item.checkpoint.config.grid}" for item in evaluated)
        raise ConfigError(
            f"the checkpoints predict on different BEV grids ({listed})",
            hint="evaluate checkpoints of one grid together, so that one table compares them",
        )
    return grids.pop()


def _choose_samples(
    labels: LabelsReader, flow: FlowCacheReader, evaluated: list[Evaluated], config: EvalConfig
) -> tuple[list[Sample], str]:
    """The frames scored, and a sentence saying how they were chosen."""
    samples = usable_samples(labels, flow)
    drives = sorted({s.drive for s in samples})
    if config.drives is not None:
        chosen = fnmatch.filter(drives, config.drives)
        if not chosen:
            raise ConfigError(f"--drives {config.drives!r} matches no drive with samples ({', '.join(drives)})")
        selection = f"drives matching {config.drives!r}"
        for item in evaluated:
            overlap = sorted(set(chosen) & set(_training_drives(item, labels) or []))
            if overlap:
                item.notes.append(f"evaluated on drives it was trained on: {', '.join(overlap)}")
    else:
        held_out = {
            tuple(item.trained_on["split"].get("val", []))
            for item in evaluated
            if _training_drives(item, labels) is not None
        }
        if len(held_out) > 1:
            raise ConfigError(
                "the checkpoints hold out different validation drives",
                hint="choose the frames to compare them on with --drives GLOB",
            )
        if held_out:
            validation = held_out.pop()
            chosen = [d for d in drives if d in validation]
            selection = "the checkpoints' validation drives"
        else:
            chosen = drives
            selection = "every drive (no checkpoint trained on these labels)"
        if not chosen:
            raise ConfigError(
                "no validation drive of the checkpoints has samples here",
                labels.path,
                hint="choose drives with --drives GLOB",
            )
    return [s for s in samples if s.drive in chosen], selection


def _training_drives(item: Evaluated, labels: LabelsReader) -> list[str] | None:
    """The drives of these labels the checkpoint trained on; None when it trained on other labels or says nothing."""
    if item.trained_on["inputs"].get("labels", {}).get("artifact_id") != labels.artifact_id:
        return None
    return list(item.trained_on["split"].get("train", []))


def _class_values(labels: LabelsReader, config: EvalConfig) -> dict[str, int]:
    """Scored class name -> class-layer value: the vehicles, or every class the labels mark."""
    labelled = labels.dataset.get("label_config", {}).get("classes", list(VEHICLE_CLASSES))
    names = [c for c in labelled if config.classes == "all" or c in VEHICLE_CLASSES]
    return {name: 1 + OBJECT_TYPES.index(name) for name in names}


# ---------------------------------------------------------------------------- the scoring pass


@torch.inference_mode()
def forward(item: Evaluated, batch: dict[str, torch.Tensor], device: torch.device) -> torch.Tensor:
    """The network's probabilities (B, 2, ...) on ``device``: on the BEV grid, or the image plane for head "front"."""
    motion = batch["motion"].to(device) if "motion" in batch else None
    return torch.sigmoid(item.checkpoint.model(batch["rgb"].to(device), motion, batch["P"].to(device)).float())


@torch.inference_mode()
def to_bev(item: Evaluated, prob: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """BEV probabilities: as they are for head "bev"; projected by IPM (the paper's baseline) for head "front"."""
    config = item.checkpoint.config
    if config.head == "bev":
        return prob
    return warp_to_bev(prob, P.to(prob.device), config.grid, config.camera_height, config.pitch)


def predict(item: Evaluated, batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, np.ndarray]:
    """BEV probabilities (B, 2, rows, cols) of a batch; for head "front" also the image-plane ones before IPM."""
    prob = forward(item, batch, device)
    result = {"bev": to_bev(item, prob, batch["P"]).cpu().numpy()}
    if item.head == "front":
        result["front"] = prob.cpu().numpy()
    return result


def _score(scope: Scope, out_dir: Path, progress: Progress) -> dict[str, BevMetrics]:
    """Every checkpoint on every frame, in the labels' order; predictions.mcap written on the way."""
    config = scope.config
    scores = {
        item.name: BevMetrics(scope.grid, scope.class_values, config.threshold, config.range_step, config.pr_bins)
        for item in scope.evaluated
    }
    loaders = [DataLoader(item.dataset, config.batch_size, num_workers=config.workers) for item in scope.evaluated]
    times = {(k.drive, k.frame): k.timestamp_ns for k in scope.labels.frames}
    progress.start("score", f"scoring {len(scope.evaluated)} checkpoint(s)", len(scope.samples))
    with _predictions_file(out_dir, scope.grid, scope.provenance, config.predictions) as writer:
        start = 0
        for batches in zip(*loaders, strict=True):
            chunk = scope.samples[start : start + len(batches[0]["rgb"])]
            start += len(chunk)
            truths = [scope.ground_truth(s.drive, s.frame) for s in chunk]
            for item, batch in zip(scope.evaluated, batches, strict=True):
                prob = predict(item, batch, scope.device)
                for i, (sample, (moving, static, class_layer)) in enumerate(zip(chunk, truths, strict=True)):
                    key = (sample.drive, sample.frame)
                    moving_prob, static_prob = prob["bev"][i]
                    scores[item.name].add(key, moving_prob, static_prob, moving, static, class_layer)
                    if writer is not None:
                        front = (prob["front"][i, 0], prob["front"][i, 1]) if "front" in prob else None
                        writer.add_frame(item.name, *key, times[key], moving_prob, static_prob, config.threshold, front)
            if writer is not None:
                for sample, (moving, static, _) in zip(chunk, truths, strict=True):
                    writer.add_labels(sample.drive, sample.frame, times[(sample.drive, sample.frame)], moving, static)
            progress.advance("score", len(chunk))
    return scores


@contextlib.contextmanager
def _predictions_file(
    out_dir: Path, grid: BEVGrid, provenance: dict[str, Any], wanted: bool
) -> Iterator[PredictionsWriter | None]:
    """predictions.mcap under a temporary name, renamed when complete; or nothing when not wanted."""
    if not wanted:
        yield None
        return
    with atomic_path(out_dir / "predictions.mcap") as tmp, PredictionsWriter(tmp, grid, provenance) as writer:
        yield writer


# ---------------------------------------------------------------------------- shown frames, speed, figures


def _shown_frames(scope: Scope, item: Evaluated, metrics: BevMetrics) -> list[ShownFrame]:
    """The hard and good frames of this checkpoint, predicted again (cheaper than keeping every prediction)."""
    config = scope.config
    number = {(s.drive, s.frame): i for i, s in enumerate(scope.samples)}
    chosen = choose_frames(metrics.frames, config.shown_good, config.shown_hard, config.shown_min_gap)
    if not chosen:
        return []
    inputs = [item.dataset[number[result.key]] for _, result in chosen]
    batch = {key: torch.stack([x[key] for x in inputs]) for key in inputs[0]}
    decisions = predict(item, batch, scope.device)["bev"] >= config.threshold
    shown = []
    for (kind, result), (moving, static) in zip(chosen, decisions, strict=True):
        drive, frame = result.key
        gt_moving, gt_static, _ = scope.ground_truth(drive, frame)
        image = scope.labels.image(drive, frame)
        shown.append(ShownFrame(kind, drive, frame, result.moving_iou, image, moving, static, gt_moving, gt_static))
    return shown


def _speed(scope: Scope, item: Evaluated, progress: Progress) -> dict[str, Any]:
    """The network alone at each batch size, and the causal pipeline frame by frame on one drive."""
    labels, samples, device, config = scope.labels, scope.samples, scope.device, scope.config
    model = item.checkpoint.model
    size = model.config.input_size
    drive = samples[0].drive
    camera = labels.camera(drive)
    P = torch.from_numpy(scale_projection(camera.P, (camera.width, camera.height), size)).float().to(device)
    progress.log(f"timing {item.name} on {device_info(device)['name']}")
    result: dict[str, Any] = {
        # Other work on the machine slows the timings; the 1-minute load average says how much there was.
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "model": model_speed(model, P, config.speed_batch_sizes, config.speed_warmup, config.speed_iterations),
    }

    # The pipeline: from decoded frames to the BEV decision, each frame with its predecessor (causal).
    flow_config = _flow_config(scope.flow)
    backend = flow_config.make_backend() if model.config.motion == "flow" else None
    frames = _consecutive_frames(samples, drive, config.speed_warmup + config.pipeline_frames)
    warmup = min(config.speed_warmup, len(frames) - 2)  # at least one timed frame
    timer = StageTimer(device)
    decisions: list[np.ndarray] = []  # what a consumer of the pipeline receives
    with timer("read"):
        previous = labels.image(drive, frames[0])
    for count, frame in enumerate(frames[1:]):
        if count == warmup:
            timer.reset()
        with timer("read"):
            image = labels.image(drive, frame)
        batch: dict[str, torch.Tensor] = {}
        if backend is not None:
            with timer("flow"):
                field = flow_at_scale(backend, previous, image, flow_config.scale)
        with timer("inputs"):
            batch["rgb"] = rgb_tensor(image, size)[None]
            batch["P"] = P[None].cpu()
            if backend is not None:
                batch["motion"] = flow_tensor(field, size)[None]
            elif model.config.motion == "rgb_prev":
                batch["motion"] = rgb_tensor(previous, size)[None]
        with timer("model"):
            prob = forward(item, batch, device)
        with timer("ipm"):
            bev = to_bev(item, prob, batch["P"])
        with timer("output"):
            decisions.append((bev[0] >= config.threshold).cpu().numpy())
        timer.frames += 1
        previous = image
    result["pipeline"] = timer.summary(PIPELINE_STAGES)
    result["pipeline"]["drive"] = drive
    return result


def _consecutive_frames(samples: list[Sample], drive: str, wanted: int) -> list[int]:
    """The first evaluated frame of ``drive``'s predecessor and up to ``wanted`` frames after it, without gaps."""
    evaluated = {s.frame for s in samples if s.drive == drive}
    frames = [min(evaluated) - 1]
    while len(frames) <= wanted and frames[-1] + 1 in evaluated:
        frames.append(frames[-1] + 1)
    return frames


def _flow_config(flow: FlowCacheReader) -> FlowConfig:
    """The flow cache's backend, preset, parameters and scale, as a configuration to compute more of the same."""
    params = dict(flow.config["params"])
    preset = params.pop("preset", None)
    return FlowConfig(backend=flow.config["backend"], preset=preset, params=params, scale=float(flow.config["scale"]))


def _write_figures(
    scope: Scope, out_dir: Path, scores: dict[str, BevMetrics], shown: dict[str, list[ShownFrame]]
) -> dict[str, Any]:
    """The PNGs, by paths relative to ``out_dir``."""
    summaries = {name: metrics.summary() for name, metrics in scores.items()}
    figures: dict[str, Any] = {
        "per_range": "figures/per_range.png",
        "pr_curves": "figures/pr_curves.png",
        "qualitative": {},
    }
    save_png(
        range_bars(
            {n: s["per_range"] for n, s in summaries.items()},
            [(HEADLINE, "mIoU (moving, static)"), ("moving_iou", "moving IoU")],
            reference=("paper, Table 3 (KITTI)", PAPER["table3"]),
        ),
        out_dir / figures["per_range"],
    )
    save_png(
        pr_curves({n: s["pr_curves"] for n, s in summaries.items()}, scope.config.threshold),
        out_dir / figures["pr_curves"],
    )
    for item in scope.evaluated:
        if shown[item.name]:
            path = f"figures/qualitative_{item.name}.png"
            save_png(qualitative_grid(shown[item.name], scope.grid, f"{item.name}: {item.variant}"), out_dir / path)
            figures["qualitative"][item.name] = path
    return figures


# ---------------------------------------------------------------------------- the report dict


def _report(
    scope: Scope,
    scores: dict[str, BevMetrics],
    shown: dict[str, list[ShownFrame]],
    speed: dict[str, dict[str, Any]],
    figures: dict[str, Any],
) -> dict[str, Any]:
    labels, flow, evaluated, config, provenance = (
        scope.labels,
        scope.flow,
        scope.evaluated,
        scope.config,
        scope.provenance,
    )
    summaries = {name: metrics.summary() for name, metrics in scores.items()}
    conventions = next(iter(scores.values())).conventions()
    conventions.update(
        shown_frames_min_gap=config.shown_min_gap,
        ground_truth=f"the labels' BEV layers of the scored classes ({', '.join(scope.class_values)}), moved onto the "
        "model's grid by majority of area (bevmod_train.transforms.GridResampler)",
        ipm="head 'front': sigmoid probabilities in the image plane projected onto the road plane "
        "(bevmod_model.ipm.warp_to_bev, bilinear) with the checkpoint's camera height and pitch, then thresholded",
    )
    comparison = []
    for item in evaluated:
        overall = summaries[item.name]["overall"]
        comparison.append(
            {
                "name": item.name,
                "variant": item.variant,
                **{
                    key: overall[key]
                    for key in (
                        HEADLINE,
                        "moving_iou",
                        "frame_mean_moving_iou",
                        "static_iou",
                        "mean_iou_moving_background",
                        "moving_precision",
                        "moving_recall",
                    )
                },
                "moving_ap": summaries[item.name]["pr_curves"]["moving"]["average_precision"],
                "fps_model": {b: s["fps"] for b, s in speed[item.name]["model"].items()},
                "fps_pipeline": speed[item.name]["pipeline"]["fps"],
            }
        )
    return {
        "meta": {
            "bevmod_eval_version": __version__,
            "artifact_id": provenance["artifact_id"],
            "created_utc": provenance["created_utc"],
            "command": provenance["command"],
            "labels": {
                "path": str(labels.path),
                "artifact_id": labels.artifact_id,
                "drives": labels.drives,
                "classes": labels.dataset.get("label_config", {}).get("classes"),
            },
            "flow": {
                "path": str(flow.path),
                "artifact_id": flow.artifact_id,
                "labels_artifact_id": flow.labels_artifact_id,
                "backend": flow.config["backend"],
                "params": flow.config["params"],
                "scale": flow.scale,
            },
            "grid": scope.grid.to_dict(),
            "labels_grid": labels.grid.to_dict(),
            "frames": {
                "evaluated": len(scope.samples),
                "drives": sorted({s.drive for s in scope.samples}),
                "selection": scope.selection,
            },
            "classes_scored": scope.class_values,
            "conventions": conventions,
            "headline": {"metric": HEADLINE, "why": HEADLINE_WHY},
            "device": device_info(scope.device),
            "speed": {
                "batch_sizes": [str(b) for b in config.speed_batch_sizes],
                "warmup": config.speed_warmup,
                "iterations": config.speed_iterations,
                "pipeline_frames": config.pipeline_frames,
                "stages": ["read", *PIPELINE_STAGES],
                "pipeline_definition": "the pipeline fps counts "
                + ", ".join(PIPELINE_STAGES)
                + " (flow from the previous frame, input tensors, network with sigmoid, IPM of a front-view head, "
                "the decision on the host); reading a frame from the labels file is shown apart, not counted. "
                "The load average (1 minute, when the timing began) says how busy the machine was: other work "
                "slows the figures.",
            },
            "versions": versions(),
            "eval_config": config.to_dict(),
            "checkpoints": [_checkpoint_meta(item) for item in evaluated],
        },
        "comparison": comparison,
        "checkpoints": {
            item.name: {
                "variant": item.variant,
                "notes": item.notes,
                "metrics": summaries[item.name],
                "speed": speed[item.name],
                "shown_frames": [
                    {"kind": s.kind, "drive": s.drive, "frame": s.frame, "moving_iou": s.moving_iou}
                    for s in shown[item.name]
                ],
            }
            for item in evaluated
        },
        "figures": figures,
        "paper": PAPER,
        "files": {
            "report_json": "report.json",
            "report_md": "report.md",
            "predictions": "predictions.mcap" if config.predictions else None,
            "predictions_topics": {item.name: bev_topic(item.name) for item in evaluated},
        },
    }


def _checkpoint_meta(item: Evaluated) -> dict[str, Any]:
    extra = item.checkpoint.extra
    train = item.train_config
    return {
        "name": item.name,
        "path": str(item.path),
        "sha256": sha256_file(item.path),
        "variant": item.variant,
        "model_config": item.checkpoint.config.to_dict(),
        "written_by": item.checkpoint.bevmod_version,
        "train": {
            "preset": train.preset,
            "variant": train.variant,
            "classes": train.classes,
            "epoch": extra.get("epoch"),
            "validation": extra.get("metrics"),
            "best": extra.get("best"),
        },
        "trained_on": item.trained_on,
        "notes": item.notes,
    }
