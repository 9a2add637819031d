"""The checkpoints under evaluation: opened, checked against the labels and flow cache, named for the report.

A checkpoint is refused where its inputs cannot be those it was trained for
(a flow cache of these labels computed with other settings than the one it
learned from; a grid the labels cannot be scored on); what eval cannot check
(a checkpoint that records no training inputs, or trained on other labels) is
a note in the report.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid, GridResampler
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig
from bevmod_model import Checkpoint, Predictor, TrainingRecord, load_checkpoint
from bevmod_model.runtimes import INT8, Calibration


@dataclass
class Evaluated:
    """One checkpoint under evaluation: its predictor (network, device, precision, flow, threshold) and notes."""

    name: str
    path: Path
    checkpoint: Checkpoint
    predictor: Predictor
    threshold_source: str
    notes: list[str] = field(default_factory=list)

    @property
    def head(self) -> str:
        return self.checkpoint.config.head

    @property
    def variant(self) -> str:
        return describe_variant(self.checkpoint)


def describe_variant(checkpoint: Checkpoint) -> str:
    """The configuration in the paper's words: motion input and how the output reaches BEV."""
    config = checkpoint.config
    motion = {"flow": "RGB + flow", "rgb_prev": "RGB + RGB(prev)", "none": "RGB"}[config.motion]
    if config.head == "front":
        return f"{motion}, front view + IPM"
    depth = ", LiDAR-supervised depth" if checkpoint.record.depth_supervision else ""
    return f"{motion}, end-to-end BEV ({config.view_transform}{depth})"


def open_checkpoint(
    path: Path,
    labels: LabelsReader,
    flow: FlowCacheReader,
    device: torch.device,
    precision: str,
    threshold: float | None,
    runtime: str = "torch",
    calibration: Callable[[Checkpoint], Calibration] | None = None,
    flip_average: bool | None = None,
    flow_weights: str | None = None,
    batch_size: int = 1,
) -> Evaluated:
    """Load a checkpoint onto ``device`` and refuse it where these inputs cannot be those it trained for.

    ``runtime`` other than "torch" exports the network to a temporary ONNX file for that runtime
    (`bevmod_model.runtimes`); the predictor's other steps stay the same. ``calibration`` gives the batches
    that precision int8 quantizes the network on. ``flip_average`` None: as the checkpoint chose. ``batch_size``:
    the frames per call that runtime auto times the runtimes at.
    """
    checkpoint = load_checkpoint(path, map_location="cpu")
    record = checkpoint.record
    notes = []
    if checkpoint.converted_from:
        notes.append(f"read from the older checkpoint format {checkpoint.converted_from}")
    if record.trained_on(labels.artifact_id):
        trained_flow = record.flow.artifact_id if record.flow else None
        if checkpoint.config.motion == "flow" and trained_flow not in (None, flow.artifact_id):
            raise StaleArtifactError(
                f"checkpoint {path} was trained on flow cache {trained_flow} of these labels, and this one "
                f"({flow.artifact_id}) was computed with other settings ({flow.config['backend']}, scale {flow.scale:g})",
                flow.path,
                hint="evaluate with the flow cache the checkpoint was trained on",
            )
    elif not record.known_inputs:
        notes.append("the checkpoint records no training inputs: its training drives are unknown")
    else:
        notes.append(
            f"trained on other labels (artifact {record.labels.artifact_id if record.labels else None}); "
            "the flow settings it trained with are not compared"
        )
    try:
        GridResampler(labels.grid, checkpoint.config.grid)
    except ConfigError as exc:
        raise ConfigError(
            f"checkpoint {path} predicts on a grid the labels cannot be scored on: {exc.message}", labels.path
        ) from None
    # The pipeline is timed with the flow the network learned from: the cache's settings (checked above).
    # ``flow_weights``: a learned flow's weights where they are not where the cache says (their digest is checked).
    flow_function = (
        FlowConfig.of_cache(flow.config, weights=flow_weights, device=str(device)).make_function()
        if checkpoint.config.motion == "flow"
        else None
    )
    batches = calibration(checkpoint) if precision == INT8 and calibration is not None else None
    predictor = Predictor(
        checkpoint,
        device,
        precision,
        flow_function,
        threshold,
        runtime,
        calibration=batches,
        flip_average=flip_average,
        batch_size=batch_size,
    )
    if predictor.flip_average:
        notes.append(f"flip averaged ({flip_source(record, flip_average)}): each frame and its mirror image through "
                     "the network, the outputs averaged")  # fmt: skip
    if batches:
        notes.append(f"int8 calibrated on {sum(len(b['rgb']) for b in batches)} frames of its training drives")
    if threshold is not None:
        source = f"--threshold {threshold:g}"
    elif record.threshold_chosen_on:
        source = f"the checkpoint's, chosen on {record.threshold_chosen_on}"
    else:
        source = "the default 0.5 (the checkpoint records no chosen threshold)"
    return Evaluated(path.stem, path, checkpoint, predictor, source, notes)


def flip_source(record: TrainingRecord, flip_average: bool | None) -> str:
    """Why flip averaging is on: the option, or the checkpoint's choice with the validation figures behind it."""
    if flip_average is not None:
        return "--flip-average"
    plain, flipped = (
        record.metrics.get(k) for k in ("val_plain_moving_iou_at_threshold", "val_flip_moving_iou_at_threshold")
    )
    if plain is None or flipped is None:
        return "the checkpoint's choice"
    return (f"the checkpoint's choice: validation moving IoU {100 * flipped:.1f} % with it, {100 * plain:.1f} % "
            "without, each at its own threshold")  # fmt: skip


def unique_names(evaluated: list[Evaluated]) -> list[Evaluated]:
    """Names for tables, files and topics: ``<run folder>-<file stem>``, numbered where two are the same."""
    seen: dict[str, int] = {}
    for item in evaluated:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{item.path.resolve().parent.name}-{item.path.stem}").strip("_")
        seen[base] = seen.get(base, 0) + 1
        item.name = base if seen[base] == 1 else f"{base}-{seen[base]}"
    return evaluated


def common_grid(evaluated: list[Evaluated]) -> BEVGrid:
    grids = {item.checkpoint.config.grid for item in evaluated}
    if len(grids) > 1:
        listed = "; ".join(f"{item.path}: {item.checkpoint.config.grid}" for item in evaluated)
        raise ConfigError(
            f"the checkpoints predict on different BEV grids ({listed})",
            hint="evaluate checkpoints of one grid together, so that one table compares them",
        )
    return grids.pop()
