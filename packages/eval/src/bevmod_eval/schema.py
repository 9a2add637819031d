"""The report's schema: typed, frozen dataclasses, written as report.json by `Report.to_json`, read back by `from_json`.

What `bevmod eval` returns, what the CLI prints and the chain reads, and what
report.md is rendered from are these types; nobody reads the report by string
paths. JSON keeps the field names; floats that are undefined (a 0/0 ratio) are
null. ``SCHEMA`` names the layout; a report of another layout is refused.

Layout::

    Report
      meta         Meta: what was evaluated and how (inputs, frames, grid, conventions, device, speed settings)
      comparison   [ComparisonRow]: a row per checkpoint (the paper's Table 2)
      checkpoints  {name: CheckpointResult}: every figure of every checkpoint
      figures      Figures: file names relative to the report folder
      paper        the paper's numbers, to set ours beside
      files        Files
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar, Union

from bevmod_core.errors import InputError

SCHEMA = "bevmod.eval-report/2"
T = TypeVar("T")


# ---------------------------------------------------------------------------- metric summaries


@dataclass(frozen=True)
class RegionSummary:
    """The IoUs of one region of the grid (everything, or a range bin), accumulated over frames."""

    moving_iou: float | None
    static_iou: float | None
    mean_iou_moving_static: float | None
    mean_iou_moving_background: float | None
    frame_mean_moving_iou: float | None
    moving_precision: float | None
    moving_recall: float | None
    static_precision: float | None
    static_recall: float | None
    frames_scored: int
    frames_empty: int
    cells: dict[str, dict[str, int]]


@dataclass(frozen=True)
class ClassSummary:
    moving_iou: float | None
    static_iou: float | None
    mean_iou_moving_static: float | None
    moving_recall: float | None
    static_recall: float | None
    moving_cells: int
    static_cells: int


@dataclass(frozen=True)
class Curve:
    """A precision-recall curve over thresholds k / bins, and its average precision."""

    thresholds: list[float]
    precision: list[float | None]
    recall: list[float | None]
    average_precision: float | None
    iou: list[float | None]  # IoU at each threshold


@dataclass(frozen=True)
class MetricsSummary:
    overall: RegionSummary
    per_range: dict[str, RegionSummary]
    per_class: dict[str, ClassSummary]
    pr_curves: dict[str, Curve]  # "moving", "static"
    frames: int

    def iou_at(self, channel: str, threshold: float) -> float | None:
        """The accumulated IoU of ``channel`` at ``threshold`` (a multiple of the curves' bin width), from its curve."""
        curve = self.pr_curves[channel]
        return curve.iou[round(threshold * len(curve.thresholds))]


# ---------------------------------------------------------------------------- speed


@dataclass(frozen=True)
class ModelSpeed:
    ms_per_batch: float
    fps: float


@dataclass(frozen=True)
class PipelineSpeed:
    """Frame by frame through `bevmod_model.Predictor`, as `bevmod predict` runs: ms per frame per stage."""

    ms_per_frame: dict[str, float]
    fps: float | None
    frames: int
    drive: str


@dataclass(frozen=True)
class Speed:
    load_average_1min: float | None  # how busy the machine was when the timing began
    precision: str
    runtime: str
    model: dict[str, ModelSpeed]  # batch size -> speed of the network alone
    pipeline: PipelineSpeed
    runtime_why: str = ""  # why this runtime and precision ran, in words (bevmod_model.runtimes.RuntimeChoice.why)


# ---------------------------------------------------------------------------- per checkpoint


@dataclass(frozen=True)
class ShownFrameRecord:
    kind: str  # "hard" or "good"
    drive: str
    frame: int
    moving_iou: float | None


@dataclass(frozen=True)
class PrecisionScore:
    """The same checkpoint on the same frames at another numeric precision, or without flip averaging: what speed
    costs in IoU, and what averaging with the mirror image gives."""

    precision: str
    moving_iou: float | None
    static_iou: float | None
    mean_iou_moving_static: float | None
    max_probability_difference: float  # largest |p - p_reference| over every cell of every frame
    runtime: str = "torch"  # the runtime it ran in (int8 runs in openvino)
    flip_average: bool = False
    threshold: float | None = None  # the decision threshold it was scored at (None in reports before it was kept)


@dataclass(frozen=True)
class CheckpointResult:
    variant: str
    notes: list[str]
    threshold: float  # the decision threshold scored
    threshold_source: str  # where it came from, in words
    metrics: MetricsSummary
    speed: Speed
    shown_frames: list[ShownFrameRecord]
    precisions: list[PrecisionScore]  # at the scoring precision first, then the others compared


@dataclass(frozen=True)
class ComparisonRow:
    name: str
    variant: str
    mean_iou_moving_static: float | None
    moving_iou: float | None
    frame_mean_moving_iou: float | None
    static_iou: float | None
    mean_iou_moving_background: float | None
    moving_precision: float | None
    moving_recall: float | None
    moving_ap: float | None
    threshold: float
    moving_iou_at_half: float | None  # the same network decided at 0.5, for comparison
    mean_iou_at_half: float | None
    fps_model: dict[str, float]
    fps_pipeline: float | None


# ---------------------------------------------------------------------------- the report


@dataclass(frozen=True)
class FramesInfo:
    evaluated: int
    drives: list[str]
    selection: str  # how they were chosen, in words


@dataclass(frozen=True)
class Meta:
    bevmod_eval_version: str
    artifact_id: str
    created_utc: str
    command: str
    code: dict[str, Any]  # bevmod version and git commit (bevmod_core.provenance.code_version)
    labels: dict[str, Any]
    flow: dict[str, Any]
    grid: dict[str, float]
    labels_grid: dict[str, float]
    frames: FramesInfo
    classes_scored: dict[str, int]  # class name -> class-layer value
    conventions: dict[str, Any]
    headline: dict[str, str]
    device: dict[str, Any]
    speed: dict[str, Any]
    versions: dict[str, str]
    eval_config: dict[str, Any]
    checkpoints: list[dict[str, Any]]


@dataclass(frozen=True)
class Figures:
    per_range: str
    pr_curves: str
    qualitative: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Files:
    report_json: str
    report_md: str
    predictions: str | None
    predictions_topics: dict[str, str]


@dataclass(frozen=True)
class Report:
    meta: Meta
    comparison: list[ComparisonRow]
    checkpoints: dict[str, CheckpointResult]
    figures: Figures
    paper: dict[str, Any]
    files: Files
    schema: str = SCHEMA

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict: field names kept, undefined (non-finite) floats null."""
        return _json_safe(dataclasses.asdict(self))

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str = "report") -> Report:
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            found = data.get("schema") if isinstance(data, dict) else type(data).__name__
            raise InputError(f"not a bevmod eval report of layout {SCHEMA!r} (found {found!r})", source)
        return from_json(cls, data)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def from_json(cls: type[T], data: Any) -> T:
    """Build dataclass ``cls`` from JSON data, following its type hints into nested dataclasses, lists and dicts."""
    return _build(cls, data)


def _build(kind: Any, data: Any) -> Any:
    origin = typing.get_origin(kind)
    if origin in (Union, types.UnionType):
        options = [a for a in typing.get_args(kind) if a is not type(None)]
        return None if data is None else _build(options[0], data)
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        hints = typing.get_type_hints(kind)
        return kind(**{f.name: _build(hints[f.name], data[f.name]) for f in dataclasses.fields(kind) if f.name in data})
    if origin is list:
        (item,) = typing.get_args(kind)
        return [_build(item, v) for v in data]
    if origin is dict:
        _, item = typing.get_args(kind)
        return {k: _build(item, v) for k, v in data.items()}
    if kind is float and isinstance(data, int):
        return float(data)
    return data
