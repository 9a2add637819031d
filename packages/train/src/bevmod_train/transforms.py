"""What turns a labelled frame into a training sample without breaking the camera-to-BEV relation.

Horizontal flip. A flip about the image's vertical centre line would give a
camera whose principal point is mirrored (KITTI's cx ≈ 609.6 of 1242 becomes
631.4: at 50 m that moves the image of a point by 1.5 m laterally), so the
flipped image would no longer look at the BEV target the way the real camera
does. We flip about the principal point instead, ``u' = 2 cx - u``: the flipped
image is then exactly the mirror world (x -> -x) seen by the same camera:
`flipped_projection`, ``P' = A P diag(-1, 1, 1, 1)``, equals P for P = K [I | 0]
and differs for bevmod's camera-2 P only by its few-millimetre rectification
offset, mirrored (it is passed on as computed). The BEV target mirrors
column-wise about x = 0, and flow mirrors with u negated. The few columns the
shift brings in from outside the frame are black, with zero flow. The grid
must be symmetric about x = 0 (`TrainConfig` checks it).

Photometric jitter changes brightness, contrast and saturation of the
network's input (at the input size), the same factors for the frame and its
predecessor, and never the geometry.

BEV targets come from the labels' grid. When the model's grid differs it must
be a coarsening of the labels' grid: cells an integer multiple of the label
cells, edges on label-cell edges, inside the labels' extent (`GridResampler`);
a coarse cell is positive where at least half of its label cells are.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_model.inputs import IMAGENET_MEAN, IMAGENET_STD


class GridResampler:
    """Maps boolean layers on ``source`` (the labels' grid) onto ``target`` (the model's) by majority of area."""

    def __init__(self, source: BEVGrid, target: BEVGrid):
        self.source, self.target = source, target
        factor = target.cell / source.cell
        col0 = (target.x_min - source.x_min) / source.cell
        row0 = (source.z_max - target.z_max) / source.cell
        whole = all(abs(v - round(v)) < 1e-6 for v in (factor, col0, row0))
        self.factor, self.col0, self.row0 = round(factor), round(col0), round(row0)
        inside = (
            whole
            and self.factor >= 1
            and self.col0 >= 0
            and self.row0 >= 0
            and self.col0 + target.cols * self.factor <= source.cols
            and self.row0 + target.rows * self.factor <= source.rows
        )
        if not inside:
            raise ConfigError(
                f"the model's BEV grid {target} is not a coarsening of the labels' grid {source}",
                hint="use cells that are a whole multiple of the label cell, edges on label-cell edges, inside the "
                "labels' extent; or label with the model's grid",
            )

    def __call__(self, layer: np.ndarray) -> np.ndarray:
        """bool (source rows, cols) -> bool (target rows, cols)."""
        if self.source == self.target:
            return layer
        f, rows, cols = self.factor, self.target.rows, self.target.cols
        window = layer[self.row0 : self.row0 + rows * f, self.col0 : self.col0 + cols * f]
        return window.reshape(rows, f, cols, f).mean(axis=(1, 3)) >= 0.5


def flip_about_principal_point(array: np.ndarray, cx: float, nearest: bool = False) -> np.ndarray:
    """Mirror an image-plane array (H, W) or (H, W, C) about the column ``u = cx`` (pixel centres at integers)."""
    height, width = array.shape[:2]
    mirror = np.array([[-1.0, 0.0, 2.0 * cx], [0.0, 1.0, 0.0]])
    interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    flipped = cv2.warpAffine(array, mirror, (width, height), flags=interpolation, borderValue=0)
    return flipped.reshape(array.shape)


def flipped_projection(P: np.ndarray) -> np.ndarray:
    """The projection of the flipped image: ``A P M`` with A the mirror u' = 2 cx - u and M mirroring x."""
    cx = P[0, 2] / P[2, 2]
    A = np.array([[-1.0, 0.0, 2.0 * cx], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return A @ P @ np.diag([-1.0, 1.0, 1.0, 1.0])


def flip_flow(flow: np.ndarray, cx: float) -> np.ndarray:
    """Mirror a flow field (H, W, 2) about ``u = cx`` of its own pixels; u changes sign."""
    flipped = flip_about_principal_point(flow, cx)
    flipped[..., 0] *= -1
    return flipped


def photometric_factors(rng: np.random.Generator, strength: float) -> tuple[float, float, float]:
    """(brightness, contrast, saturation) factors, each uniform in [1 - strength, 1 + strength]."""
    b, c, s = rng.uniform(1 - strength, 1 + strength, size=3)
    return float(b), float(c), float(s)


def jitter(rgb: torch.Tensor, factors: tuple[float, float, float]) -> torch.Tensor:
    """Brightness, contrast (about the mean grey) and saturation (about each pixel's grey) of a network input.

    ``rgb`` is (3, H, W) normalised as `bevmod_model.inputs.rgb_tensor` makes it;
    the jitter works on the [0, 1] colours underneath, at the input size.
    """
    brightness, contrast, saturation = factors
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    x = (rgb * std + mean) * brightness
    grey = (x * torch.tensor([0.299, 0.587, 0.114]).view(3, 1, 1)).sum(dim=0, keepdim=True)
    x = (x - grey.mean()) * contrast + grey.mean()
    grey = (grey - grey.mean()) * contrast + grey.mean()
    x = grey + (x - grey) * saturation
    return (x.clamp(0, 1) - mean) / std
