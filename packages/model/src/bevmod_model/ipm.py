"""Inverse perspective mapping: the homography between the image and the BEV ground plane.

Frames. Points are in the rectified camera-2 frame (x right, y down, z
forward). The road is a plane ``camera_height`` metres below the camera. The
*road frame* is the camera frame with the camera's pitch taken out: same
origin, y down to the road, so a road point is ``(x, camera_height, z)`` there
and ``(x, z)`` are its BEV coordinates. A positive pitch tilts the camera down
towards the road: ``p_cam = rot_x(pitch) @ p_road``. With pitch 0, the default,
the road frame is the camera frame and BEV is the camera-2 xz-plane the labels
use.

Pixels. Image coordinates are those of ``P``: integer ``(u, v)`` at pixel
centres, as in KITTI's calibration (and `bevmod_core.kitti.calib.scale_projection`).
BEV coordinates are those of `BEVGrid.to_pixel`: cell ``(row, col)`` spans
``[col, col + 1) x [row, row + 1)``, so a cell's centre is at ``col + 0.5``.

Every function takes ``P`` either as a numpy (3, 4) array or as a torch
(..., 3, 4) tensor; the homography is written once, in torch.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor

from bevmod_core.geometry import rot_x
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti.calib import KITTI_CAMERA_HEIGHT


def homography_image_from_bev(
    P: Tensor | np.ndarray, grid: BEVGrid, camera_height: float = KITTI_CAMERA_HEIGHT, pitch: float = 0.0
) -> Tensor | np.ndarray:
    """3x3 ``H`` with ``(u, v, 1) ~ H @ (col, row, 1)`` for the road point of BEV coordinates ``(col, row)``.

    The third homogeneous coordinate is the road point's depth for a ``P`` whose
    third row is ``(0, 0, 1, t)`` (KITTI's), so it is positive for points in front
    of the camera.
    """
    if isinstance(P, np.ndarray):
        return _image_from_bev(torch.from_numpy(P.astype(np.float64)), grid, camera_height, pitch).numpy()
    return _image_from_bev(P, grid, camera_height, pitch)


def _image_from_bev(P: Tensor, grid: BEVGrid, camera_height: float, pitch: float) -> Tensor:
    R_cam_road = P.new_tensor(rot_x(pitch))
    # The road point of BEV coordinates (col, row): x = x_min + cell col, y = camera_height, z = z_max - cell row.
    G_road_bev = P.new_tensor([[grid.cell, 0.0, grid.x_min], [0.0, 0.0, camera_height], [0.0, -grid.cell, grid.z_max]])
    translation_column = P[..., :, 3:] @ P.new_tensor([[0.0, 0.0, 1.0]])
    return P[..., :, :3] @ R_cam_road @ G_road_bev + translation_column


def homography_bev_from_image(
    P: Tensor | np.ndarray, grid: BEVGrid, camera_height: float = KITTI_CAMERA_HEIGHT, pitch: float = 0.0
) -> Tensor | np.ndarray:
    """3x3 ``H`` with ``(col, row, 1) ~ H @ (u, v, 1)``: where an image pixel lands on the road, in BEV coordinates.

    Only meaningful for pixels below the horizon (the image of the road).
    """
    H = homography_image_from_bev(P, grid, camera_height, pitch)
    return np.linalg.inv(H) if isinstance(H, np.ndarray) else torch.linalg.inv(H)


def bev_sampling_grid(
    P: Tensor,
    grid: BEVGrid,
    image_size: tuple[int, int],
    camera_height: float = KITTI_CAMERA_HEIGHT,
    pitch: float = 0.0,
) -> Tensor:
    """`F.grid_sample` coordinates (align_corners=False) of every BEV cell centre's road point in the image.

    ``P`` (B, 3, 4) projects into images of ``image_size`` (width, height).
    Returns (B, rows, cols, 2). A cell whose road point is behind the camera
    gets coordinates outside the image, so that grid_sample's zero padding
    blanks it instead of sampling its mirror image.
    """
    # Pixel coordinates need float32 even under bf16 autocast: a bf16 u of 1000 is off by 4 pixels.
    with torch.autocast(P.device.type, enabled=False):
        H = _image_from_bev(P.float(), grid, camera_height, pitch)
        rows = torch.arange(grid.rows, dtype=torch.float32, device=P.device) + 0.5
        cols = torch.arange(grid.cols, dtype=torch.float32, device=P.device) + 0.5
        r, c = torch.meshgrid(rows, cols, indexing="ij")
        centres = torch.stack([c, r, torch.ones_like(c)], dim=-1)  # (rows, cols, 3)
        uvw = torch.einsum("bij,rcj->brci", H, centres)
        depth = uvw[..., 2:]
        uv = uvw[..., :2] / depth.clamp(min=1e-6)
        size = torch.tensor(image_size, dtype=torch.float32, device=P.device)
        normalised = (uv + 0.5) / size * 2 - 1  # pixel centre u sits at (u + 0.5) / width of the image's span
        outside = torch.full_like(normalised, -2.0)
        # The clamp keeps far-off coordinates finite for grid_sample's integer arithmetic.
        return torch.where(depth > 0, normalised, outside).clamp(-2.0, 2.0)


def warp_to_bev(
    image: Tensor,
    P: Tensor,
    grid: BEVGrid,
    camera_height: float = KITTI_CAMERA_HEIGHT,
    pitch: float = 0.0,
    mode: str = "bilinear",
) -> Tensor:
    """Resample image-plane maps (B, C, h, w) onto the BEV grid (B, C, rows, cols), assuming everything is road.

    ``P`` (B, 3, 4) projects into the map's own pixels (scale it to (w, h)).
    Cells whose road point falls outside the image, or behind the camera, are 0.
    ``mode`` is grid_sample's: "bilinear" for features and probabilities,
    "nearest" for label maps.
    """
    h, w = image.shape[-2:]
    sampling = bev_sampling_grid(P, grid, (w, h), camera_height, pitch)
    # Sample in float32 at least: a bf16 grid coordinate is off by pixels at the image's far edge.
    dtype = torch.promote_types(image.dtype, torch.float32)
    return F.grid_sample(image.to(dtype), sampling.to(dtype), mode=mode, padding_mode="zeros", align_corners=False)


def project_front_to_bev(
    front: np.ndarray,
    P: np.ndarray,
    grid: BEVGrid,
    camera_height: float = KITTI_CAMERA_HEIGHT,
    pitch: float = 0.0,
    mode: str = "bilinear",
) -> np.ndarray:
    """Project one front-view map (H, W) or (H, W, C) into the BEV grid: (rows, cols) or (rows, cols, C).

    This is the paper's IPM baseline: a prediction made in the image plane,
    re-projected as if it lay on the road. ``P`` (3, 4) projects into the
    map's (W, H) pixels. Bilinear results are float32; "nearest" keeps the
    dtype of ``front``, so a label map stays a label map.
    """
    channels = front[..., None] if front.ndim == 2 else front
    batch = torch.from_numpy(np.ascontiguousarray(channels, dtype=np.float32)).permute(2, 0, 1)[None]
    warped = warp_to_bev(
        batch, torch.from_numpy(np.asarray(P, dtype=np.float64))[None], grid, camera_height, pitch, mode
    )
    out = warped[0].permute(1, 2, 0).numpy()
    out = out[..., 0] if front.ndim == 2 else out
    return out.astype(front.dtype) if mode == "nearest" else out
