"""`ModelConfig`: everything that decides the network's shape, frozen and stored in every checkpoint."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti.calib import KITTI_CAMERA_HEIGHT
from bevmod_model.egomotion import EGO_CHANNELS

MOTION_CHANNELS = {"flow": 2, "rgb_prev": 3, "none": 0}
HEADS = ("bev", "front")
VIEW_TRANSFORMS = ("learned", "ipm", "lift", "none")
OUTPUT_CHANNELS = ("moving", "static")  # two independent logits, for the paper's weighted binary cross-entropy
LIFT_POOLINGS = ("sum", "mean")
STRIDES = (2, 4, 8, 16, 32)  # of the encoder's five feature maps, the decoder's skips


@dataclass(frozen=True)
class ModelConfig:
    """Everything that decides the network's shape; stored in every checkpoint."""

    motion: str = "flow"  # "flow" (u, v), "rgb_prev" (the previous frame), "none" (RGB only, an ablation)
    # motion "flow": the flow derotated by the camera's known motion, and that motion's translational field, as the
    # motion stream's four channels in place of the raw flow (`bevmod_model.egomotion`); needs the frames' poses
    ego_motion: bool = False
    head: str = "bev"  # "bev": logits on the grid; "front": logits in the image plane (the IPM baseline)
    view_transform: str = "learned"  # head "bev": "learned" | "ipm" | "lift"; head "front": "none"
    input_size: tuple[int, int] = (832, 256)  # (width, height) the frames are resized to
    grid: BEVGrid = field(default_factory=BEVGrid)
    camera_height: float = KITTI_CAMERA_HEIGHT  # metres above the road (ipm, lift)
    pitch: float = 0.0  # radians, positive = camera tilted down towards the road (ipm, lift)
    encoder_width: int = 64  # ResNet18's widths are w, w, 2w, 4w, 8w; ImageNet weights need torchvision's 64
    decoder_widths: tuple[int, int, int, int, int] = (256, 128, 64, 32, 16)  # of the conv before each upsampling
    lift_depth_bins: int = 32  # lift: depth bins along each pixel's ray
    # lift: "sum" of the features splatted into a cell (lift-splat's), or "mean", the sum over 1 + the cell's
    # total depth probability, so that a far cell, which few pixels reach, speaks as loudly as a near one
    lift_pooling: str = "sum"

    def __post_init__(self) -> None:
        # Lists from JSON or YAML become tuples, so that equal configurations compare equal.
        object.__setattr__(self, "input_size", tuple(self.input_size))
        object.__setattr__(self, "decoder_widths", tuple(self.decoder_widths))
        if self.motion not in MOTION_CHANNELS:
            raise ConfigError(f"motion input {self.motion!r} is not one of {', '.join(MOTION_CHANNELS)}")
        if self.ego_motion and self.motion != "flow":
            raise ConfigError(f"ego_motion inputs derotate the flow: they need motion 'flow', not {self.motion!r}")
        if self.head not in HEADS:
            raise ConfigError(f"head {self.head!r} is not one of {', '.join(HEADS)}")
        if self.view_transform not in VIEW_TRANSFORMS:
            raise ConfigError(f"view transform {self.view_transform!r} is not one of {', '.join(VIEW_TRANSFORMS)}")
        if (self.head == "front") != (self.view_transform == "none"):
            raise ConfigError(
                f"head {self.head!r} with view transform {self.view_transform!r}",
                hint="head 'front' predicts in the image plane and takes view_transform='none'; "
                "head 'bev' takes 'learned', 'ipm' or 'lift'",
            )
        if len(self.input_size) != 2 or not all(isinstance(n, int) and n >= 32 for n in self.input_size):
            raise ConfigError(f"input size {self.input_size} must be (width, height), whole numbers of at least 32")
        if not self.camera_height > 0 or not abs(self.pitch) < math.pi / 4:
            raise ConfigError(f"camera height {self.camera_height} m must be > 0, |pitch| {self.pitch} rad < pi/4")
        if self.encoder_width < 1 or len(self.decoder_widths) != 5 or min(self.decoder_widths) < 1:
            raise ConfigError(
                f"encoder width {self.encoder_width}, decoder widths {self.decoder_widths}: "
                "need an encoder width of at least 1 and five decoder widths of at least 1"
            )
        if self.lift_pooling not in LIFT_POOLINGS:
            raise ConfigError(f"lift pooling {self.lift_pooling!r} is not one of {', '.join(LIFT_POOLINGS)}")
        if self.lift_depth_bins < 2:
            raise ConfigError(f"lift depth bins {self.lift_depth_bins} must be at least 2")

    @property
    def motion_channels(self) -> int:
        return MOTION_CHANNELS[self.motion] + (EGO_CHANNELS if self.ego_motion else 0)

    @property
    def output_size(self) -> tuple[int, int]:
        """(rows, cols) of the logits: the BEV grid's shape, or the input's (height, width) for head "front"."""
        return self.grid.shape if self.head == "bev" else (self.input_size[1], self.input_size[0])

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data.update(
            grid=self.grid.to_dict(), input_size=list(self.input_size), decoder_widths=list(self.decoder_widths)
        )
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown model configuration keys {unknown}", hint=f"known: {', '.join(sorted(known))}")
        values = dict(data)
        if "grid" in values:
            values["grid"] = BEVGrid.from_dict(values["grid"])
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(f"invalid model configuration: {exc}") from None


def downsampled(size: tuple[int, int], stride: int) -> tuple[int, int]:
    """Size of a map at ``stride``: every stride-2 layer (kernel 2p+1, padding p) rounds up."""
    return math.ceil(size[0] / stride), math.ceil(size[1] / stride)
