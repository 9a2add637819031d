"""The scoring pass: every checkpoint on every chosen frame, through its `Predictor`, against the ground truth.

Inputs are made from the labels MCAP and the flow cache by
`bevmod_model.inputs.network_inputs` (as training makes them, without
augmentation), probabilities by `Predictor.batch` (as `bevmod predict` makes
them, IPM included for a front head). predictions.mcap is written on the way.
The same frames are also predicted at the other precisions asked for, to put
the IoU that speed costs beside the figures, and without flip averaging where
it is on, to show what it gives.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid
from bevmod_core.labels import LabelsReader
from bevmod_core.metrics import Confusion, mean_defined
from bevmod_core.predictions import PredictionsWriter
from bevmod_core.progress import Progress
from bevmod_core.samples import Sample, SampleReaders, usable_samples
from bevmod_eval.checkpoints import Evaluated
from bevmod_eval.figures import ShownFrame, choose_frames
from bevmod_eval.metrics import BevMetrics
from bevmod_eval.schema import PrecisionScore
from bevmod_eval.selection import GroundTruth
from bevmod_model import Checkpoint, ModelConfig, Predictor, load_checkpoint
from bevmod_model.inputs import network_inputs
from bevmod_model.runtimes import Calibration


class EvalFrames(Dataset):
    """The network inputs of the scored frames for one model configuration; readers opened in each process."""

    def __init__(self, labels: LabelsReader, flow: FlowCacheReader, samples: list[Sample], config: ModelConfig):
        self.readers, self.samples, self.config = SampleReaders(labels.path, flow.path), samples, config
        self.cameras = {d: labels.camera(d).P for d in {s.drive for s in samples}}

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, number: int) -> dict[str, torch.Tensor]:
        labels, flow = self.readers()
        s = self.samples[number]
        motion = self.config.motion
        previous = labels.image(s.drive, s.frame - 1) if motion == "rgb_prev" else None
        field = flow.flow(s.drive, s.frame) if motion == "flow" else None
        ego = labels.camera_motion(s.drive, s.frame) if self.config.ego_motion else None
        return network_inputs(self.config, labels.image(s.drive, s.frame), self.cameras[s.drive], previous, field, ego)


@dataclass
class PrecisionCheck:
    """One checkpoint again at another precision (or flip setting): cell counts at its threshold, and the largest
    difference from the scored probabilities."""

    predictor: Predictor
    moving: Confusion = field(default_factory=Confusion)
    static: Confusion = field(default_factory=Confusion)
    max_difference: float = 0.0

    def add(self, prob: np.ndarray, reference: np.ndarray, truth: tuple[np.ndarray, np.ndarray]) -> None:
        threshold = self.predictor.threshold
        self.moving += Confusion.of(prob[0] >= threshold, truth[0])
        self.static += Confusion.of(prob[1] >= threshold, truth[1])
        self.max_difference = max(self.max_difference, float(np.abs(prob - reference).max()))

    def score(self) -> PrecisionScore:
        return PrecisionScore(
            self.predictor.precision,
            self.moving.iou,
            self.static.iou,
            mean_defined(self.moving.iou, self.static.iou),
            self.max_difference,
            self.predictor.runtime,
            self.predictor.flip_average,
            self.predictor.threshold,
        )


def calibration_frames(
    labels: LabelsReader, flow: FlowCacheReader, count: int, batch_size: int
) -> Callable[[Checkpoint], Calibration]:
    """For a checkpoint, batches of the inputs of ``count`` frames spread over its training drives: what int8
    calibrates on. Training drives, so that the drives it is scored on stay unseen by every step."""

    def batches(checkpoint: Checkpoint) -> Calibration:
        record = checkpoint.record
        trained = set(record.train_drives) if record.trained_on(labels.artifact_id) else set()
        samples = [s for s in usable_samples(labels, flow) if s.drive in trained]
        if not samples:
            raise ConfigError(
                "--precision int8 calibrates on frames of the checkpoint's training drives, and these labels hold "
                "none of them",
                labels.path,
                hint="evaluate with the labels and flow cache it was trained on",
            )
        picked = sorted({round(i) for i in np.linspace(0, len(samples) - 1, min(count, len(samples)))})
        frames = EvalFrames(labels, flow, [samples[i] for i in picked], checkpoint.config)
        return list(DataLoader(frames, batch_size))

    return batches


def precision_checks(item: Evaluated, precisions: tuple[str, ...], threshold: float | None) -> list[PrecisionCheck]:
    """A second network per precision other than the scored one's in torch (its own copy: channels-last conversion
    happens in place; where another runtime scored, torch at the same precision too), and where the scored one
    flip-averages, one without it (at the scored precision; fp32 where another runtime scored), decided at the
    threshold chosen for that (``threshold``: the one given for all, else each setting's own). All in torch."""
    main = item.predictor
    scored = (main.precision, main.runtime)
    settings = [(precision, main.flip_average) for precision in precisions if (precision, "torch") != scored]
    if main.flip_average:
        settings.append((main.precision if main.runtime == "torch" else "fp32", False))
    checks = []
    for precision, flip in settings:
        checkpoint = load_checkpoint(item.path, map_location="cpu")
        decide_at = main.threshold if flip == main.flip_average else threshold
        checks.append(
            PrecisionCheck(Predictor(checkpoint, main.device, precision, main.flow, decide_at, flip_average=flip))
        )
    return checks


def score(
    labels: LabelsReader,
    flow: FlowCacheReader,
    evaluated: list[Evaluated],
    samples: list[Sample],
    truth: GroundTruth,
    metrics: dict[str, BevMetrics],
    checks: dict[str, list[PrecisionCheck]],
    writer: PredictionsWriter | None,
    batch_size: int,
    workers: int,
    progress: Progress,
) -> None:
    """Every checkpoint on every frame, in the labels' order, into ``metrics`` (and ``checks``, and ``writer``)."""
    loaders = [
        DataLoader(EvalFrames(labels, flow, samples, item.checkpoint.config), batch_size, num_workers=workers)
        for item in evaluated
    ]
    times = {(k.drive, k.frame): k.timestamp_ns for k in labels.frames}
    progress.start("score", f"scoring {len(evaluated)} checkpoint(s)", len(samples))
    start = 0
    for batches in zip(*loaders, strict=True):
        chunk = samples[start : start + len(batches[0]["rgb"])]
        start += len(chunk)
        truths = [truth(s.drive, s.frame) for s in chunk]
        for item, batch in zip(evaluated, batches, strict=True):
            bev, front = item.predictor.batch(batch)
            bev_np = bev.cpu().numpy()
            others = [check.predictor.batch(batch)[0].cpu().numpy() for check in checks[item.name]]
            for i, (sample, (moving, static, class_layer)) in enumerate(zip(chunk, truths, strict=True)):
                key = (sample.drive, sample.frame)
                metrics[item.name].add(key, bev_np[i, 0], bev_np[i, 1], moving, static, class_layer)
                for check, prob in zip(checks[item.name], others, strict=True):
                    check.add(prob[i], bev_np[i], (moving, static))
                if writer is not None:
                    front_i = None if front is None else (front[i, 0].cpu().numpy(), front[i, 1].cpu().numpy())
                    writer.add_frame(
                        item.name, *key, times[key], bev_np[i, 0], bev_np[i, 1], item.predictor.threshold, front_i
                    )
        if writer is not None:
            for sample, (moving, static, _) in zip(chunk, truths, strict=True):
                writer.add_labels(sample.drive, sample.frame, times[(sample.drive, sample.frame)], moving, static)
        progress.advance("score", len(chunk))


@contextlib.contextmanager
def predictions_file(
    out_dir: Path, grid: BEVGrid, provenance: dict[str, Any], wanted: bool
) -> Iterator[PredictionsWriter | None]:
    """predictions.mcap under a temporary name, renamed when complete; or nothing when not wanted."""
    if not wanted:
        yield None
        return
    with atomic_path(out_dir / "predictions.mcap") as tmp, PredictionsWriter(tmp, grid, provenance) as writer:
        yield writer


def shown_frames(
    labels: LabelsReader,
    flow: FlowCacheReader,
    item: Evaluated,
    samples: list[Sample],
    metrics: BevMetrics,
    truth: GroundTruth,
    good: int,
    hard: int,
    min_gap: int,
) -> list[ShownFrame]:
    """The hard and good frames of this checkpoint, predicted again (cheaper than keeping every prediction)."""
    number = {(s.drive, s.frame): i for i, s in enumerate(samples)}
    chosen = choose_frames(metrics.frames, good, hard, min_gap)
    if not chosen:
        return []
    frames = EvalFrames(labels, flow, samples, item.checkpoint.config)
    inputs = [frames[number[result.key]] for _, result in chosen]
    batch = {key: torch.stack([x[key] for x in inputs]) for key in inputs[0]}
    bev, _ = item.predictor.batch(batch)
    decisions = bev.cpu().numpy() >= item.predictor.threshold
    shown = []
    for (kind, result), (moving, static) in zip(chosen, decisions, strict=True):
        drive, frame = result.key
        gt_moving, gt_static, _ = truth(drive, frame)
        image = labels.image(drive, frame)
        shown.append(ShownFrame(kind, drive, frame, result.moving_iou, image, moving, static, gt_moving, gt_static))
    return shown
