"""The network's input contract: how a frame, a flow field and the previous frame become tensors.

- RGB (and the previous frame for motion "rgb_prev"): float in [0, 1],
  normalised with ImageNet's mean and std, as the ResNet18 weights expect.
- Flow: (u, v) in pixels divided by the flow field's own (width, height), so
  a flow field means the same at every resolution and resizing it to the
  input size needs no rescaling. Values are small (KITTI's largest motions,
  ~100 px of 1242, give ~0.1); the first BatchNorm rescales them.
- Ego-motion (``ModelConfig.ego_motion``): the flow derotated by the camera's
  motion from the previous frame and that motion's translational field, four
  channels normalised as the flow, computed on the input grid from the scaled
  P (`bevmod_model.egomotion`).
- Resizing is bilinear with pixel centres aligned (align_corners=False,
  antialiased when shrinking), the convention of
  `bevmod_core.kitti.calib.scale_projection`, which scales P to the same size.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor

from bevmod_core.kitti.calib import scale_projection
from bevmod_model.config import ModelConfig
from bevmod_model.egomotion import ego_motion_channels

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def resize(channels_first: Tensor, size: tuple[int, int]) -> Tensor:
    """Resize (C, H, W) to ``size`` (width, height), pixel centres aligned."""
    width, height = size
    if tuple(channels_first.shape[-2:]) == (height, width):
        return channels_first
    return F.interpolate(channels_first[None], size=(height, width), mode="bilinear", antialias=True)[0]


def rgb_tensor(image: np.ndarray, size: tuple[int, int]) -> Tensor:
    """An RGB uint8 image (H, W, 3) as the network's normalised (3, height, width) input at ``size`` (width, height)."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {image.dtype} {image.shape}")
    x = resize(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255.0, size)
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return (x - mean) / std


def flow_tensor(flow: np.ndarray, size: tuple[int, int]) -> Tensor:
    """A flow field (H, W, 2) of (u, v) in pixels as the network's (2, height, width) input at ``size`` (width, height)."""
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"expected a flow field (H, W, 2), got {flow.shape}")
    h, w = flow.shape[:2]
    normalised = torch.from_numpy(np.ascontiguousarray(flow, dtype=np.float32)).permute(2, 0, 1)
    normalised = normalised / torch.tensor([w, h], dtype=torch.float32).view(2, 1, 1)
    return resize(normalised, size)


def network_inputs(
    config: ModelConfig,
    image: np.ndarray,
    P: np.ndarray,
    previous: np.ndarray | None = None,
    flow: np.ndarray | None = None,
    camera_motion: np.ndarray | None = None,
) -> dict[str, Tensor]:
    """One frame as the network of ``config`` takes it (no batch axis): ``rgb``, ``motion`` and ``P`` at the input size.

    ``image`` (and ``previous`` for motion "rgb_prev") RGB uint8 (H, W, 3);
    ``flow`` (h, w, 2) from the previous frame to this one, at any scale, for
    motion "flow"; ``camera_motion`` (4, 4) from the previous frame's camera to
    this one's (`bevmod_core.geometry.camera_motion`) for ego-motion inputs;
    ``P`` (3, 4) projects into ``image``. ``motion`` is left out
    for motion "none". Training (before its augmentation), evaluation and
    prediction all make their inputs here.
    """
    height, width = image.shape[:2]
    size = config.input_size
    P_input = scale_projection(P, (width, height), size)
    item = {"rgb": rgb_tensor(image, size), "P": torch.from_numpy(P_input.astype(np.float32))}
    if config.motion == "flow":
        if flow is None:
            raise ValueError("motion 'flow' needs the flow field from the previous frame")
        item["motion"] = flow_tensor(flow, size)
        if config.ego_motion:
            if camera_motion is None:
                raise ValueError("ego-motion inputs need the camera's motion from the previous frame")
            item["motion"] = torch.from_numpy(ego_motion_channels(item["motion"].numpy(), P_input, camera_motion))
    elif config.motion == "rgb_prev":
        if previous is None:
            raise ValueError("motion 'rgb_prev' needs the previous frame")
        item["motion"] = rgb_tensor(previous, size)
    return item
