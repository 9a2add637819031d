"""The view transforms: how the encoder's image-plane maps reach the BEV grid, at every decoder scale.

    learned  adaptive average pooling; the decoder learns the projection (the paper's)
    ipm      flat-ground homography from P, sampled with grid_sample
    lift     per-pixel depth distribution, features summed into BEV cells (lift-splat)
    none     head "front": stay in the image plane

Each takes the five fused maps (strides 2 .. 32) and P (B, 3, 4) projecting
into the network's input, and gives five maps on `bev_grid_at_stride` grids.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor, nn

from bevmod_core.geometry import rot_x
from bevmod_core.grid import BEVGrid
from bevmod_model.config import STRIDES, ModelConfig, downsampled
from bevmod_model.ipm import warp_to_bev


def bev_grid_at_stride(grid: BEVGrid, stride: int) -> BEVGrid:
    """The BEV grid of a decoder stage: cells ``stride`` times larger, as many as cover ``grid``.

    Anchored at the far-left corner (row 0, col 0), so each of its cells holds
    exactly ``stride`` x ``stride`` cells of ``grid``; the excess at the near and
    right edges is what the decoder crops after each upsampling.
    """
    rows, cols = downsampled(grid.shape, stride)
    cell = grid.cell * stride
    return BEVGrid(grid.x_min, grid.x_min + cols * cell, grid.z_max - rows * cell, grid.z_max, cell)


def projection_at_stride(P: Tensor, stride: int) -> Tensor:
    """``P`` (B, 3, 4) for an encoder map at ``stride``.

    Pixel j of such a map is centred on input pixel ``stride * j``: every
    stride-2 layer of the ResNet (7x7 pad 3, 3x3 pad 1, 1x1 pad 0) centres its
    output j on its input 2j. So pixel coordinates divide by the stride,
    without the half-pixel shift of an image resize.
    """
    return P * P.new_tensor([1.0 / stride, 1.0 / stride, 1.0]).view(3, 1)


class ImagePlane(nn.Module):
    """Head "front": the decoder works in the image plane, on the encoder's maps as they are."""

    def forward(self, maps: list[Tensor], P: Tensor | None) -> list[Tensor]:
        return maps


class ResampleToBEV(nn.Module):
    """View transform "learned" (the paper's): pool each map to the BEV size at its stride.

    Adaptive average pooling works for any input aspect, shrinking or
    growing. It keeps only the coarse layout (image bottom = near, left =
    left); the decoder's convolutions learn the projection.
    """

    def __init__(self, grids: list[BEVGrid]):
        super().__init__()
        self.sizes = [g.shape for g in grids]

    def forward(self, maps: list[Tensor], P: Tensor | None) -> list[Tensor]:
        return [F.adaptive_avg_pool2d(m, size) for m, size in zip(maps, self.sizes, strict=True)]


class FlatGroundIPM(nn.Module):
    """View transform "ipm": sample each map at the image of every BEV cell's road point (flat ground, from P)."""

    def __init__(self, grids: list[BEVGrid], camera_height: float, pitch: float):
        super().__init__()
        self.grids, self.camera_height, self.pitch = grids, camera_height, pitch

    def forward(self, maps: list[Tensor], P: Tensor) -> list[Tensor]:
        return [
            warp_to_bev(m, projection_at_stride(P, stride), grid, self.camera_height, self.pitch)
            for m, stride, grid in zip(maps, STRIDES, self.grids, strict=True)
        ]


class LiftSplat(nn.Module):
    """View transform "lift": lift-splat (Philion & Fidler, ECCV 2020) at every scale.

    A 1x1 conv predicts a distribution over depth bins for every pixel; the
    pixel's features, weighted by each bin's probability, are added to the BEV
    cell under the point at that depth on the pixel's ray (a pillar over the
    whole height). The bins reach a quarter beyond the grid's far edge, so a
    pixel with no road under it (sky, far background) can send its features
    nowhere.
    """

    def __init__(self, grids: list[BEVGrid], widths: tuple[int, ...], camera_height: float, pitch: float, bins: int):
        super().__init__()
        self.grids, self.pitch = grids, pitch
        self.depth = nn.ModuleList(nn.Conv2d(w, bins, 1) for w in widths)
        self.depths: Tensor
        far = 1.25 * math.hypot(grids[0].z_max, camera_height)
        self.register_buffer("depths", (torch.arange(bins) + 0.5) * (far / bins), persistent=False)

    def forward(self, maps: list[Tensor], P: Tensor) -> list[Tensor]:
        return [
            self.splat(m, head(m).softmax(dim=1), projection_at_stride(P, stride), grid)
            for m, head, stride, grid in zip(maps, self.depth, STRIDES, self.grids, strict=True)
        ]

    def splat(self, features: Tensor, depth_probs: Tensor, P: Tensor, grid: BEVGrid) -> Tensor:
        """Sum ``features`` (B, C, h, w) weighted by ``depth_probs`` (B, D, h, w) into (B, C, rows, cols)."""
        batch, channels, h, w = features.shape
        cells = grid.rows * grid.cols
        # Accumulate in float32 (under autocast too): a near cell sums thousands of contributions.
        # Contiguous (B, C, h*w), even from channels_last maps: scatter_add_ along h*w is 3x slower otherwise.
        features = features.float().flatten(2).contiguous()
        depth_probs = depth_probs.float().flatten(2).contiguous()
        bev = features.new_zeros(batch, channels, cells + 1)  # the extra cell collects points off the grid
        with torch.no_grad(), torch.autocast(P.device.type, enabled=False):
            rays, origin = self.rays_in_road_frame(P.float(), h, w)
        # One depth bin at a time keeps memory at one map's size, in training too.
        for d, depth in enumerate(self.depths):
            with torch.no_grad():
                points = depth * rays - origin  # (B, 3, h*w) road points at this depth, x and z used
                col = torch.floor((points[:, 0] - grid.x_min) / grid.cell)  # BEVGrid.to_pixel
                row = torch.floor((grid.z_max - points[:, 2]) / grid.cell)
                inside = (col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows)
                index = torch.where(inside, row * grid.cols + col, cells).long()
            bev.scatter_add_(2, index[:, None].expand(-1, channels, -1), features * depth_probs[:, d : d + 1])
        return bev[..., :cells].view(batch, channels, grid.rows, grid.cols)

    def rays_in_road_frame(self, P: Tensor, h: int, w: int) -> tuple[Tensor, Tensor]:
        """Per pixel, ``ray`` and ``origin`` (B, 3, h*w) in the road frame with ``point = depth * ray - origin``.

        From ``depth * (u, v, 1) = M X + p`` for ``P = [M | p]``.
        """
        v, u = torch.meshgrid(
            torch.arange(h, dtype=P.dtype, device=P.device),
            torch.arange(w, dtype=P.dtype, device=P.device),
            indexing="ij",
        )
        pixels = torch.stack([u.flatten(), v.flatten(), torch.ones_like(u.flatten())])  # (3, h*w)
        M_inv = torch.linalg.inv(P[:, :, :3])
        R_road_cam = torch.as_tensor(rot_x(self.pitch).T, dtype=P.dtype, device=P.device)
        return R_road_cam @ M_inv @ pixels, R_road_cam @ M_inv @ P[:, :, 3:]


def make_view_transform(config: ModelConfig, widths: tuple[int, ...]) -> nn.Module:
    if config.head == "front":
        return ImagePlane()
    grids = [bev_grid_at_stride(config.grid, stride) for stride in STRIDES]
    if config.view_transform == "learned":
        return ResampleToBEV(grids)
    if config.view_transform == "ipm":
        return FlatGroundIPM(grids, config.camera_height, config.pitch)
    return LiftSplat(grids, widths, config.camera_height, config.pitch, config.lift_depth_bins)
