"""Flip averaging: the network on a frame and on its mirror image, the mirror's output mirrored back, averaged.

The mirror is the one training flips with (`bevmod_train.transforms`, which
takes `flipped_projection` from here): about
the principal point, ``u' = 2 cx - u``, which is the world mirrored (x -> -x)
seen by the same camera, ``P' = A P diag(-1, 1, 1, 1)``; flow's u changes
sign. A BEV map mirrors column-wise about x = 0 (the grid must be symmetric
about it), an image-plane map about ``u = cx`` as the inputs do. The few
columns the mirror brings in from beyond the frame are zeros, as in training.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor

from bevmod_core.errors import ConfigError
from bevmod_model.config import ModelConfig


def check_mirrorable(config: ModelConfig) -> None:
    """Refuse a grid that mirroring about x = 0 would not map onto itself."""
    grid = config.grid
    if config.head == "bev" and not grid.symmetric:
        raise ConfigError(
            f"flip averaging mirrors the BEV grid about x = 0, and this network's grid spans x {grid.x_min}.."
            f"{grid.x_max} m"
        )


def flipped_projection(P: np.ndarray) -> np.ndarray:
    """The projection of the flipped image: ``A P M`` with A the mirror u' = 2 cx - u and M mirroring x."""
    cx = P[0, 2] / P[2, 2]
    A = np.array([[-1.0, 0.0, 2.0 * cx], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return A @ P @ np.diag([-1.0, 1.0, 1.0, 1.0])


def mirrored_projection(P: Tensor) -> Tensor:
    """`flipped_projection` of each of a batch of projections (B, 3, 4), in float64."""
    flipped = [flipped_projection(one) for one in P.detach().cpu().double().numpy()]
    return torch.from_numpy(np.stack(flipped)).to(P.device)


def mirror_image(x: Tensor, P: Tensor) -> Tensor:
    """(B, C, H, W) image-plane maps mirrored about the column ``u = cx`` of each one's P (pixel centres at integers)."""
    batch, _, height, width = x.shape
    cx = (P[:, 0, 2] / P[:, 2, 2]).to(torch.float32)
    u = torch.arange(width, dtype=torch.float32, device=x.device)
    v = torch.arange(height, dtype=torch.float32, device=x.device)
    source_u = 2.0 * cx[:, None] - u  # (B, W): output column u shows input column 2 cx - u
    grid_u = (2.0 * source_u / (width - 1) - 1.0)[:, None, :].expand(batch, height, width)
    grid_v = (2.0 * v / (height - 1) - 1.0)[None, :, None].expand(batch, height, width)
    grid = torch.stack([grid_u, grid_v], dim=-1)
    return F.grid_sample(x.float(), grid, mode="bilinear", padding_mode="zeros", align_corners=True).to(x.dtype)


def mirrored_inputs(batch: dict[str, Tensor], motion: str) -> dict[str, Tensor]:
    """The network's inputs for the mirror images of a batch: rgb, motion (flow's u negated) and P."""
    P = batch["P"]
    out = {"rgb": mirror_image(batch["rgb"], P), "P": mirrored_projection(P).to(P.dtype)}
    if "motion" in batch:
        out["motion"] = mirror_image(batch["motion"], P)
        if motion == "flow":  # the u of each field: the flow's, or the derotated flow's and tau's (ego-motion)
            out["motion"][:, 0::2] *= -1
    return out


def unmirror(prob: Tensor, P: Tensor, head: str) -> Tensor:
    """Probabilities of the mirror images, mirrored back: BEV column-wise about x = 0, image plane about cx."""
    return prob.flip(-1) if head == "bev" else mirror_image(prob, P)


def flip_averaged(plain: Tensor, of_mirror: Tensor, P: Tensor, head: str) -> Tensor:
    """The flip-averaged probabilities: the frames' own averaged with their mirror images', mirrored back."""
    return (plain + unmirror(of_mirror, P.to(of_mirror.device), head)) / 2
