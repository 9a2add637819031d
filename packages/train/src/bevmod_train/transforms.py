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

Zoom (for the view transforms that take the camera, ``ipm`` and ``lift``):
the image is scaled by s about the principal point, ``u' = s (u - cx) + cx``,
as a camera of focal length s f would see the same world, and P becomes
``A P`` with that same A; flow scales by s, depth (camera z) and the BEV
target stay as they are. The network is told the new camera, so the
camera-to-BEV relation stays true; the learned view transform, which does not
take the camera, cannot be zoomed (`TrainConfig` refuses it).

Photometric jitter changes brightness, contrast and saturation of the
network's input (at the input size), the same factors for the frame and its
predecessor, and never the geometry.

BEV targets come from the labels' grid, moved onto the model's by
`bevmod_core.grid.GridResampler` (a coarsening, by majority of area).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from bevmod_model.inputs import IMAGENET_MEAN, IMAGENET_STD
from bevmod_model.mirror import flipped_projection


def flip_about_principal_point(array: np.ndarray, cx: float, nearest: bool = False) -> np.ndarray:
    """Mirror an image-plane array (H, W) or (H, W, C) about the column ``u = cx`` (pixel centres at integers)."""
    height, width = array.shape[:2]
    mirror = np.array([[-1.0, 0.0, 2.0 * cx], [0.0, 1.0, 0.0]])
    interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    flipped = cv2.warpAffine(array, mirror, (width, height), flags=interpolation, borderValue=0)
    return flipped.reshape(array.shape)


def flip_flow(flow: np.ndarray, cx: float) -> np.ndarray:
    """Mirror a flow field (H, W, 2) about ``u = cx`` of its own pixels; u changes sign."""
    flipped = flip_about_principal_point(flow, cx)
    flipped[..., 0] *= -1
    return flipped


def flipped(item: dict[str, torch.Tensor], bev_target: bool, motion: str) -> dict[str, torch.Tensor]:
    """A sample at the input size, mirrored about its principal point: images, flow (u negated), depth, target, P.

    ``item`` holds rgb (3, H, W), motion (flow (2, H, W), ego-motion fields (4, H, W) or the previous frame), depth (H, W), target (2, ...)
    and P (3, 4) projecting into the input, perhaps cell_weight (rows, cols); a BEV target and its cell weights
    mirror about x = 0, an image-plane target like the images.
    """
    P = item["P"].double().numpy()
    cx = float(P[0, 2] / P[2, 2])
    out = dict(item)
    out["rgb"] = _flip_channels(item["rgb"], cx)
    if "motion" in item:
        out["motion"] = _flip_channels(item["motion"], cx)
        if motion == "flow":  # the u of each field: the flow's, or the derotated flow's and tau's (ego-motion)
            out["motion"][0::2] *= -1
    out["depth"] = torch.from_numpy(flip_about_principal_point(item["depth"].numpy(), cx, nearest=True))
    if bev_target:
        out["target"] = item["target"].flip(-1)
        if "cell_weight" in item:
            out["cell_weight"] = item["cell_weight"].flip(-1)
    else:
        mirrored = [flip_about_principal_point(t.numpy().view(np.uint8), cx, nearest=True) > 0 for t in item["target"]]
        out["target"] = torch.from_numpy(np.stack(mirrored))
    out["P"] = torch.from_numpy(flipped_projection(P).astype(np.float32))
    return out


def zoomed(item: dict[str, torch.Tensor], scale: float, bev_target: bool, motion: str) -> dict[str, torch.Tensor]:
    """A sample at the input size seen with ``scale`` times the focal length, about the principal point.

    Images and flow bilinear (flow values times ``scale``: its displacements grow with the image; so do the
    ego-motion fields, exactly), depth and an
    image-plane target nearest; what the zoom brings in from beyond the frame is 0 (mean colour, no flow, no
    return). P becomes ``A P``.
    """
    P = item["P"].double().numpy()
    cx, cy = float(P[0, 2] / P[2, 2]), float(P[1, 2] / P[2, 2])
    A = np.array([[scale, 0.0, (1 - scale) * cx], [0.0, scale, (1 - scale) * cy], [0.0, 0.0, 1.0]])
    out = dict(item)
    out["rgb"] = _warp_channels(item["rgb"], A)
    if "motion" in item:
        out["motion"] = _warp_channels(item["motion"], A) * (scale if motion == "flow" else 1.0)
    out["depth"] = torch.from_numpy(_warp(item["depth"].numpy(), A, nearest=True))
    if not bev_target:
        out["target"] = torch.from_numpy(
            np.stack([_warp(t.numpy().view(np.uint8), A, nearest=True) > 0 for t in item["target"]])
        )
    out["P"] = torch.from_numpy((A @ P).astype(np.float32))
    return out


def _warp(array: np.ndarray, A: np.ndarray, nearest: bool = False) -> np.ndarray:
    height, width = array.shape[:2]
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(array, A[:2], (width, height), flags=flags, borderValue=0).reshape(array.shape)


def _warp_channels(x: torch.Tensor, A: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(_warp(x.permute(1, 2, 0).numpy(), A)).permute(2, 0, 1).contiguous()


def _flip_channels(x: torch.Tensor, cx: float) -> torch.Tensor:
    """(C, H, W) float mirrored about the column u = cx, bilinear."""
    return torch.from_numpy(flip_about_principal_point(x.permute(1, 2, 0).numpy(), cx)).permute(2, 0, 1).contiguous()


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
