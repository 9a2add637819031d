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


class DepthNet(nn.Module):
    """Categorical depth for every pixel at stride 4, from the fused maps at strides 4, 8 and 16.

    Two 3x3 convolutions over the three maps (the coarser two upsampled) give
    logits over the depth bins: enough context to place an object by its
    contact with the road and its apparent size. These logits are what a
    LiDAR-supervised run trains against the projected scans (CaDDN, BEVDepth).
    """

    STRIDE = 4

    def __init__(self, widths: tuple[int, ...], bins: int):
        super().__init__()
        hidden = max(32, 2 * widths[1])
        self.conv1 = nn.Conv2d(widths[1] + widths[2] + widths[3], hidden, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(hidden)
        self.conv2 = nn.Conv2d(hidden, hidden, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(hidden)
        self.logits = nn.Conv2d(hidden, bins, 1)

    def forward(self, maps: list[Tensor]) -> Tensor:
        """(B, D, h4, w4) depth logits from the five maps at strides 2 .. 32."""
        size = maps[1].shape[-2:]
        x = torch.cat([maps[1], *(resize_to(m, size) for m in maps[2:4])], dim=1)
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        return self.logits(x)


def resize_to(x: Tensor, size: torch.Size | tuple[int, int]) -> Tensor:
    """Bilinear, with the first and last pixels aligned: pixel j of a map at stride s is centred on input pixel s*j."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)


def depth_bin_centres(grid: BEVGrid, camera_height: float, bins: int) -> Tensor:
    """Bin centres (camera z, metres) from 0 to a quarter beyond the grid's far corner: uniform, ``far / bins`` wide."""
    far = 1.25 * math.hypot(grid.z_max, camera_height)
    return (torch.arange(bins, dtype=torch.float32) + 0.5) * (far / bins)


class LiftSplat(nn.Module):
    """View transform "lift": lift-splat (Philion & Fidler, ECCV 2020) at every scale, with one depth net.

    `DepthNet` gives each pixel a distribution over depth bins (camera z);
    resized to every scale, it weights the pixel's features, which are added to
    the BEV cell under the point at that depth on the pixel's ray (a pillar over
    the whole height). The bins reach a quarter beyond the grid's far edge, so a
    pixel with no road under it (sky, far background) can send its features
    nowhere. ``forward`` also returns the depth logits, for supervision.
    """

    def __init__(
        self,
        grids: list[BEVGrid],
        widths: tuple[int, ...],
        camera_height: float,
        pitch: float,
        bins: int,
        pooling: str = "sum",
    ):
        super().__init__()
        self.grids, self.pitch, self.pooling = grids, pitch, pooling
        self.depth_net = DepthNet(widths, bins)
        self.depths: Tensor
        self.register_buffer("depths", depth_bin_centres(grids[0], camera_height, bins), persistent=False)

    def forward(self, maps: list[Tensor], P: Tensor) -> tuple[list[Tensor], Tensor]:
        logits = self.depth_net(maps)
        # The bins innermost in memory (channels-last): the softmax then runs along contiguous memory and the
        # column splat's product reads the probabilities without a copy: forward and backward 1.17x faster.
        bins_last = logits.contiguous(memory_format=torch.channels_last)
        bev = []
        for m, stride, grid in zip(maps, STRIDES, self.grids, strict=True):
            probs = resize_to(bins_last, m.shape[-2:]).permute(0, 2, 3, 1).softmax(dim=-1).permute(0, 3, 1, 2)
            bev.append(self.pool(m, probs, projection_at_stride(P, stride), grid))
        return bev, logits

    def pool(self, features: Tensor, depth_probs: Tensor, P: Tensor, grid: BEVGrid) -> Tensor:
        """The splat of one map, summed, or (pooling "mean") divided by 1 + each cell's total depth probability."""
        if self.pooling == "sum":
            return self.splat(features, depth_probs, P, grid)
        ones = features.new_ones(features.shape[0], 1, *features.shape[2:])
        splatted = self.splat(torch.cat([features, ones], dim=1), depth_probs, P, grid)
        return splatted[:, :-1] / (1.0 + splatted[:, -1:])

    def splat(self, features: Tensor, depth_probs: Tensor, P: Tensor, grid: BEVGrid) -> Tensor:
        """Sum ``features`` (B, C, h, w) weighted by ``depth_probs`` (B, D, h, w) into (B, C, rows, cols)."""
        batch, _, h, w = features.shape
        with torch.no_grad(), torch.autocast(P.device.type, enabled=False):
            rays, origin = self.rays_in_road_frame(P.float(), h, w)
            # With the camera level (pitch 0) and no skew, a point's x and z depend on its column and depth only,
            # not on its row: the rows can then be summed before the splat, one matrix product instead of D scatters.
            columns = rays.view(batch, 3, h, w)[:, [0, 2]]
            separable = bool((columns - columns[:, :, :1]).abs().max() < 1e-6)
        if separable:
            return self.splat_columns(features, depth_probs, rays.view(batch, 3, h, w), origin, grid)
        return self.splat_pixels(features, depth_probs, rays, origin, grid)

    def splat_columns(
        self, features: Tensor, depth_probs: Tensor, rays: Tensor, origin: Tensor, grid: BEVGrid
    ) -> Tensor:
        """The splat when a point's cell does not depend on its row: rows summed per column and depth bin first."""
        batch, channels = features.shape[:2]
        # Per column u, features (C, h) times probabilities (h, D): (B, w, C, D). Under autocast the product
        # runs in bf16 (accumulating in fp32); the scatter adds in float32.
        summed = torch.matmul(features.permute(0, 3, 1, 2), depth_probs.permute(0, 3, 2, 1))
        x = self.depths * rays[:, 0, 0, :, None] - origin[:, 0:1]  # (B, w, D)
        z = self.depths * rays[:, 2, 0, :, None] - origin[:, 2:3]
        values = summed.permute(0, 2, 1, 3).reshape(batch, channels, -1)  # (B, C, w * D), as x and z flatten
        bev = self._scatter(values, x.flatten(1), z.flatten(1), grid)
        return bev[..., :-1].view(batch, channels, grid.rows, grid.cols)

    def splat_pixels(
        self, features: Tensor, depth_probs: Tensor, rays: Tensor, origin: Tensor, grid: BEVGrid
    ) -> Tensor:
        """The splat in general: one depth bin at a time, every pixel, keeping memory at one map's size."""
        features = features.flatten(2)
        depth_probs = depth_probs.flatten(2)
        bev = None
        for d, depth in enumerate(self.depths):
            points = depth * rays - origin  # (B, 3, h*w) road points at this depth, x and z used
            added = self._scatter(features * depth_probs[:, d : d + 1], points[:, 0], points[:, 2], grid)
            bev = added if bev is None else bev + added
        assert bev is not None
        return bev[..., :-1].view(*bev.shape[:2], grid.rows, grid.cols)

    @staticmethod
    def _scatter(values: Tensor, x: Tensor, z: Tensor, grid: BEVGrid) -> Tensor:
        """``values`` (B, C, N) added into the cells under the road points (x, z) (B, N): (B, C, cells + 1).

        Float32 even under autocast (a near cell sums thousands of contributions); the last cell collects
        the points off the grid.
        """
        batch, channels, _ = values.shape
        cells = grid.rows * grid.cols
        with torch.no_grad():
            col = torch.floor((x - grid.x_min) / grid.cell)  # BEVGrid.to_pixel
            row = torch.floor((grid.z_max - z) / grid.cell)
            inside = (col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows)
            index = torch.where(inside, row * grid.cols + col, cells).long()
        # Contiguous (B, C, N), even from channels_last maps: scatter_add_ along N is 3x slower otherwise.
        bev = values.new_zeros(batch, channels, cells + 1, dtype=torch.float32)
        return bev.scatter_add_(2, index[:, None].expand(-1, channels, -1), values.float().contiguous())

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
    return LiftSplat(grids, widths, config.camera_height, config.pitch, config.lift_depth_bins, config.lift_pooling)
