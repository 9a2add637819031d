"""bevmod label: KITTI raw drives to one MCAP of moving/static objects, BEV and front-view masks.

Read the result with `bevmod_core.labels.LabelsReader`.
"""

from bevmod_label.config import LabelConfig
from bevmod_label.motion import MotionDecision, decide_motion
from bevmod_label.overrides import Override, read_overrides
from bevmod_label.pipeline import LabelSummary, label_kitti

__all__ = [
    "LabelConfig",
    "LabelSummary",
    "MotionDecision",
    "Override",
    "decide_motion",
    "label_kitti",
    "read_overrides",
]
