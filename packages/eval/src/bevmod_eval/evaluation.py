"""`evaluate`: checkpoints scored on the same frames of a labels MCAP, written as a report.

The steps, in order: open and cross-check the inputs (`checkpoints`); choose
the frames and the classes (`selection`); one scoring pass, every checkpoint
on every frame through its `bevmod_model.Predictor`, writing predictions.mcap
(`scoring`); the shown frames; speed, through the same predictor
(`speed`); figures; the typed report (`schema`), written as report.json and
report.md (`report`).

A front-view checkpoint (head "front") predicts in the image plane; its
probabilities are projected into BEV by the predictor with the checkpoint's
camera height and pitch (the paper's IPM baseline), then scored by the same
code as the others.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from bevmod_core.atomic import exclusive_lock, writable_folder
from bevmod_core.errors import ConfigError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti.calib import scale_projection
from bevmod_core.labels import LabelsReader
from bevmod_core.predictions import bev_topic
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import code_version, make_provenance, sha256_file, versions
from bevmod_core.samples import Sample, check_pair
from bevmod_eval import __version__
from bevmod_eval.checkpoints import Evaluated, common_grid, open_checkpoint, unique_names
from bevmod_eval.figures import ShownFrame, pr_curves, qualitative_grid, range_bars, save_png
from bevmod_eval.metrics import BevMetrics
from bevmod_eval.report import HEADLINE, HEADLINE_WHY, PAPER, write_report
from bevmod_eval.schema import (
    CheckpointResult,
    ComparisonRow,
    Figures,
    Files,
    FramesInfo,
    Meta,
    MetricsSummary,
    PrecisionScore,
    Report,
    ShownFrameRecord,
    Speed,
)
from bevmod_eval.scoring import (
    PrecisionCheck,
    calibration_frames,
    precision_checks,
    predictions_file,
    score,
    shown_frames,
)
from bevmod_eval.selection import CLASS_SETS, GroundTruth, choose_samples, scored_classes
from bevmod_eval.speed import PIPELINE_STAGES, device_info, model_speed, pipeline_speed
from bevmod_model.runtime import DEVICES, PRECISIONS, choose_device, cpu_has_bf16
from bevmod_model.runtimes import AUTO, INT8, RUNTIMES, choose_runtime


@dataclass(frozen=True)
class EvalConfig:
    drives: tuple[str, ...] | None = None  # drive names or globs; None: the checkpoints' validation drives (or all)
    device: str = "auto"  # "auto" (CUDA when there is one), "cpu" or "cuda"
    precision: str = "auto"  # of the scored and timed network: "fp32", "bf16" or "auto" (bf16 where the hardware
    # computes it natively: the IoU it costs is measured in every report, beside fp32); "int8" with runtime openvino
    runtime: str = "auto"  # of the scored and timed network: "auto" (the fastest that keeps the decisions,
    # bevmod_model.runtimes.choose_runtime), "torch", "onnxruntime" or "openvino" (the network exported to ONNX);
    # the other precisions, and torch fp32 where another runtime scored, are compared in torch
    compare_precisions: tuple[str, ...] | None = None  # also scored, for the IoU they cost; None: fp32 and bf16 where
    # the hardware computes bf16 natively (elsewhere bf16 is emulated, slow and pointless to measure)
    calibration_frames: int = 64  # of the checkpoint's training drives, that int8 quantizes the network on
    batch_size: int = 8
    workers: int = 0  # data-loader worker processes
    classes: str = "vehicles"  # ground-truth classes scored: "vehicles" (Car, Van, Truck; the paper's) or "all"
    threshold: float | None = None  # on each channel's sigmoid; None: each checkpoint's own (chosen on validation)
    # Also each frame's mirror image, the outputs averaged (bevmod_model.mirror); None: as each checkpoint chose on
    # its validation drives. Where it is on, the same frames are also scored without it.
    flip_average: bool | None = None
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
    flow_weights: str | None = None  # a learned flow's weights file, where it is not where the flow cache says

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed_batch_sizes", tuple(self.speed_batch_sizes))
        if isinstance(self.drives, str):
            object.__setattr__(self, "drives", (self.drives,))
        elif self.drives is not None:
            object.__setattr__(self, "drives", tuple(self.drives))
        if self.compare_precisions is not None:
            object.__setattr__(self, "compare_precisions", tuple(self.compare_precisions))
        if self.device not in DEVICES and not self.device.startswith("cuda:"):
            raise ConfigError(f"device {self.device!r} is not one of {', '.join(DEVICES)}")
        if self.runtime not in (AUTO, *RUNTIMES):
            raise ConfigError(f"runtime {self.runtime!r} is not one of {', '.join((AUTO, *RUNTIMES))}")
        if self.precision == INT8:
            choose_runtime(self.runtime, self.precision, torch.device("cpu"))  # refused outside openvino
        elif self.precision not in PRECISIONS or any(p not in PRECISIONS for p in self.compare_precisions or ()):
            raise ConfigError(f"precisions must be among {', '.join(PRECISIONS)} (and int8 with --runtime openvino)")
        if self.calibration_frames < 1:
            raise ConfigError(f"calibration frames must be at least 1, got {self.calibration_frames}")
        if self.classes not in CLASS_SETS:
            raise ConfigError(f"classes {self.classes!r} is not one of {', '.join(CLASS_SETS)}")
        threshold_ok = self.threshold is None or 0 < self.threshold < 1
        if self.batch_size < 1 or self.workers < 0 or not threshold_ok or self.range_step <= 0:
            raise ConfigError(
                f"need batch size >= 1, workers >= 0, 0 < threshold < 1, range step > 0; got {self.batch_size}, "
                f"{self.workers}, {self.threshold}, {self.range_step}"
            )
        if min(self.speed_batch_sizes, default=0) < 1 or self.speed_iterations < 1 or self.pipeline_frames < 1:
            raise ConfigError("speed batch sizes, iterations and pipeline frames must be at least 1")
        if self.speed_warmup < 0:
            raise ConfigError(f"speed warm-up runs must be >= 0, got {self.speed_warmup}")

    def precisions_compared(self, device: torch.device) -> tuple[str, ...]:
        if self.compare_precisions is not None:
            return self.compare_precisions
        native_bf16 = torch.cuda.is_bf16_supported() if device.type == "cuda" else cpu_has_bf16()
        return ("fp32", "bf16") if native_bf16 else ("fp32",)

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["speed_batch_sizes"] = list(self.speed_batch_sizes)
        data["drives"] = None if self.drives is None else list(self.drives)
        data["compare_precisions"] = None if self.compare_precisions is None else list(self.compare_precisions)
        return data


def evaluate(
    checkpoints: Sequence[str | Path],
    labels_path: str | Path,
    flow_path: str | Path,
    out_dir: str | Path,
    config: EvalConfig | None = None,
    progress: Progress | None = None,
) -> Report:
    """Evaluate ``checkpoints`` on the labels and flow cache; write the report into ``out_dir``; return it."""
    config = config or EvalConfig()
    progress = progress or NullProgress()
    if not checkpoints:
        raise ConfigError("no checkpoint to evaluate")
    out_dir = Path(out_dir)
    device = choose_device(config.device)
    with contextlib.ExitStack() as stack:
        labels = stack.enter_context(LabelsReader(Path(labels_path)))
        flow = stack.enter_context(FlowCacheReader(Path(flow_path)))
        check_pair(labels, flow)
        calibration = calibration_frames(labels, flow, config.calibration_frames, config.batch_size)
        opened = [
            open_checkpoint(
                Path(p),
                labels,
                flow,
                device,
                config.precision,
                config.threshold,
                config.runtime,
                calibration,
                config.flip_average,
                flow_weights=config.flow_weights,
                batch_size=config.batch_size,
            )
            for p in checkpoints
        ]
        evaluated = unique_names(opened)
        grid = common_grid(evaluated)
        samples, selection = choose_samples(labels, flow, evaluated, config.drives)
        classes = scored_classes(labels, config.classes)
        for item in evaluated:
            trained = item.checkpoint.record.classes
            if item.checkpoint.record.known_inputs and (trained is None) != (config.classes == "all"):
                trained_text = "'all'" if trained is None else ", ".join(trained)
                item.notes.append(f"trained on classes {trained_text}, scored on {config.classes!r}")
        provenance = make_provenance(
            "eval",
            config.to_dict(),
            {
                "labels_artifact_id": labels.artifact_id,
                "flow_artifact_id": flow.artifact_id,
                "checkpoints": {item.name: sha256_file(item.path) for item in evaluated},
            },
        )
        truth = GroundTruth(labels, grid, classes)
        # The inputs are checked: only now is anything written, by one `bevmod eval` at a time.
        stack.enter_context(exclusive_lock(writable_folder(out_dir, "report folder") / ".lock", "eval", out_dir))
        _forget_earlier_report(out_dir)
        metrics = {
            item.name: BevMetrics(grid, classes, item.predictor.threshold, config.range_step, config.pr_bins)
            for item in evaluated
        }
        checks = {
            item.name: precision_checks(item, config.precisions_compared(device), config.threshold)
            for item in evaluated
        }
        with predictions_file(out_dir, grid, provenance, config.predictions) as writer:
            score(labels, flow, evaluated, samples, truth, metrics, checks, writer, config.batch_size, config.workers,
                  progress)  # fmt: skip
        summaries = {name: m.summary() for name, m in metrics.items()}
        shown = {
            item.name: shown_frames(
                labels,
                flow,
                item,
                samples,
                metrics[item.name],
                truth,
                config.shown_good,
                config.shown_hard,
                config.shown_min_gap,
            )
            for item in evaluated
        }
        speed = {item.name: _speed(labels, samples, item, config, progress) for item in evaluated}
        figures = _write_figures(out_dir, evaluated, summaries, shown, grid)
        results = {
            item.name: CheckpointResult(
                variant=item.variant,
                notes=item.notes,
                threshold=item.predictor.threshold,
                threshold_source=item.threshold_source,
                metrics=summaries[item.name],
                speed=speed[item.name],
                shown_frames=[ShownFrameRecord(s.kind, s.drive, s.frame, s.moving_iou) for s in shown[item.name]],
                precisions=_precisions(item, summaries[item.name], checks[item.name]),
            )
            for item in evaluated
        }
        meta = _meta(labels, flow, evaluated, samples, selection, grid, classes, metrics, device, config, provenance)
        report = Report(
            meta=meta,
            comparison=[_comparison_row(item, results[item.name]) for item in evaluated],
            checkpoints=results,
            figures=figures,
            paper=PAPER,
            files=Files(
                "report.json",
                "report.md",
                "predictions.mcap" if config.predictions else None,
                {item.name: bev_topic(item.name) for item in evaluated},
            ),
        )
        write_report(out_dir, report)  # still under the lock: a second eval cannot start between figures and report
    return report


def _forget_earlier_report(out_dir: Path) -> None:
    """report.json is written last, as the sign of a complete report: an earlier one goes before anything new."""
    for name in ("report.json", "report.md"):
        (out_dir / name).unlink(missing_ok=True)


def _precisions(item: Evaluated, summary: MetricsSummary, checks: list[PrecisionCheck]) -> list[PrecisionScore]:
    overall = summary.overall
    predictor = item.predictor
    main = PrecisionScore(
        predictor.precision, overall.moving_iou, overall.static_iou, overall.mean_iou_moving_static, 0.0,
        predictor.runtime, predictor.flip_average, predictor.threshold,
    )  # fmt: skip
    return [main, *(check.score() for check in checks)]


def _speed(
    labels: LabelsReader, samples: list[Sample], item: Evaluated, config: EvalConfig, progress: Progress
) -> Speed:
    """The network alone at each batch size, and the causal pipeline frame by frame on the first drive."""
    predictor = item.predictor
    drive = samples[0].drive
    camera = labels.camera(drive)
    P = torch.from_numpy(scale_projection(camera.P, (camera.width, camera.height), predictor.config.input_size))
    progress.log(f"timing {item.name} on {device_info(predictor.device)['name']} ({predictor.runtime_choice})")
    # Other work on the machine slows the timings; the 1-minute load average says how much there was.
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    model = model_speed(predictor, P, config.speed_batch_sizes, config.speed_warmup, config.speed_iterations)
    frames = _consecutive_frames(samples, drive, config.speed_warmup + config.pipeline_frames)
    pipeline = pipeline_speed(predictor, labels, drive, frames, config.speed_warmup)
    return Speed(load, predictor.precision, predictor.runtime, model, pipeline, predictor.runtime_choice.why)


def _consecutive_frames(samples: list[Sample], drive: str, wanted: int) -> list[int]:
    """The first evaluated frame of ``drive``'s predecessor and up to ``wanted`` frames after it, without gaps."""
    evaluated = {s.frame for s in samples if s.drive == drive}
    frames = [min(evaluated) - 1]
    while len(frames) <= wanted and frames[-1] + 1 in evaluated:
        frames.append(frames[-1] + 1)
    return frames


def _write_figures(
    out_dir: Path,
    evaluated: list[Evaluated],
    summaries: dict[str, MetricsSummary],
    shown: dict[str, list[ShownFrame]],
    grid: Any,
) -> Figures:
    """The PNGs, by paths relative to ``out_dir``."""
    figures = Figures(per_range="figures/per_range.png", pr_curves="figures/pr_curves.png")
    save_png(
        range_bars(
            {n: s.per_range for n, s in summaries.items()},
            [(HEADLINE, "mIoU (moving, static)"), ("moving_iou", "moving IoU")],
            reference=("paper, Table 3 (KITTI)", PAPER["table3"]),
        ),
        out_dir / figures.per_range,
    )
    thresholds = {item.name: item.predictor.threshold for item in evaluated}
    save_png(pr_curves({n: s.pr_curves for n, s in summaries.items()}, thresholds), out_dir / figures.pr_curves)
    for item in evaluated:
        if shown[item.name]:
            path = f"figures/qualitative_{item.name}.png"
            save_png(qualitative_grid(shown[item.name], grid, f"{item.name}: {item.variant}"), out_dir / path)
            figures.qualitative[item.name] = path
    return figures


def _comparison_row(item: Evaluated, result: CheckpointResult) -> ComparisonRow:
    overall = result.metrics.overall
    at_half = (result.metrics.iou_at("moving", 0.5), result.metrics.iou_at("static", 0.5))
    return ComparisonRow(
        name=item.name,
        variant=item.variant,
        mean_iou_moving_static=overall.mean_iou_moving_static,
        moving_iou=overall.moving_iou,
        frame_mean_moving_iou=overall.frame_mean_moving_iou,
        static_iou=overall.static_iou,
        mean_iou_moving_background=overall.mean_iou_moving_background,
        moving_precision=overall.moving_precision,
        moving_recall=overall.moving_recall,
        moving_ap=result.metrics.pr_curves["moving"].average_precision,
        threshold=result.threshold,
        moving_iou_at_half=at_half[0],
        mean_iou_at_half=None if None in at_half else (at_half[0] + at_half[1]) / 2,  # type: ignore[operator]
        fps_model={b: s.fps for b, s in result.speed.model.items()},
        fps_pipeline=result.speed.pipeline.fps,
    )


def _meta(
    labels: LabelsReader,
    flow: FlowCacheReader,
    evaluated: list[Evaluated],
    samples: list[Sample],
    selection: str,
    grid: Any,
    classes: dict[str, int],
    metrics: dict[str, BevMetrics],
    device: torch.device,
    config: EvalConfig,
    provenance: dict[str, Any],
) -> Meta:
    conventions = next(iter(metrics.values())).conventions()
    conventions.update(
        decision_threshold="each checkpoint's own (see its threshold_source), unless --threshold is given",
        shown_frames_min_gap=config.shown_min_gap,
        ground_truth=f"the labels' BEV layers of the scored classes ({', '.join(classes)}), moved onto the "
        "model's grid by majority of area (bevmod_core.grid.GridResampler)",
        ipm="head 'front': sigmoid probabilities in the image plane projected onto the road plane "
        "(bevmod_model.ipm.warp_to_bev, bilinear) with the checkpoint's camera height and pitch, then thresholded",
    )
    return Meta(
        bevmod_eval_version=__version__,
        artifact_id=provenance["artifact_id"],
        created_utc=provenance["created_utc"],
        command=provenance["command"],
        code=code_version(),
        labels={
            "path": str(labels.path),
            "artifact_id": labels.artifact_id,
            "drives": labels.drives,
            "classes": labels.dataset.get("label_config", {}).get("classes"),
        },
        flow={
            "path": str(flow.path),
            "artifact_id": flow.artifact_id,
            "labels_artifact_id": flow.labels_artifact_id,
            "backend": flow.config["backend"],
            "params": flow.config["params"],
            "scale": flow.scale,
        },
        grid=grid.to_dict(),
        labels_grid=labels.grid.to_dict(),
        frames=FramesInfo(len(samples), sorted({s.drive for s in samples}), selection),
        classes_scored=classes,
        conventions=conventions,
        headline={"metric": HEADLINE, "why": HEADLINE_WHY},
        device=device_info(device),
        speed={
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
        versions=versions(),
        eval_config=config.to_dict(),
        checkpoints=[_checkpoint_meta(item) for item in evaluated],
    )


def _checkpoint_meta(item: Evaluated) -> dict[str, Any]:
    record = item.checkpoint.record
    return {
        "name": item.name,
        "path": str(item.path),
        "sha256": sha256_file(item.path),
        "variant": item.variant,
        "model_config": item.checkpoint.config.to_dict(),
        "written_by": item.checkpoint.bevmod_version,
        "record": {k: v for k, v in record.to_dict().items() if k not in ("train_config", "provenance")},
        "notes": item.notes,
    }
