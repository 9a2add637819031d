"""BEV-MODNet: two ResNet18 encoders (RGB, motion) fused at every scale, decoded onto the BEV grid.

::

    rgb    (B, 3, H, W)   ─ ResNet18 ─▶ maps at strides 2, 4, 8, 16, 32 ─┐
                                                                       ├─ fusion: concat + 1x1 conv, per scale
    motion (B, 2|3, H, W) ─ ResNet18 ─▶ maps at strides 2, 4, 8, 16, 32 ─┘
                                   │
                                   ▼  view transform, per scale: image plane ─▶ BEV grid at that stride
                                        learned  adaptive average pooling; the decoder learns the projection (paper)
                                        ipm      flat-ground homography from P, sampled with grid_sample
                                        lift     per-pixel depth distribution, features summed into BEV cells
                                        none     head "front": stay in the image plane
                                   ▼  decoder: 5 x [3x3 conv ─ 4x4 transposed conv, x2], skips concatenated
    logits (B, 2, rows, cols), or (B, 2, H, W) for head "front"; channel 0 moving, 1 static

Read top to bottom: the configuration, the encoder, fusion, the view
transforms, the decoder, the network, and loading ImageNet weights.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor, nn

from bevmod_core.errors import ConfigError, InputError
from bevmod_core.geometry import rot_x
from bevmod_core.grid import BEVGrid
from bevmod_model.ipm import KITTI_CAMERA_HEIGHT, warp_to_bev

MOTION_CHANNELS = {"flow": 2, "rgb_prev": 3, "none": 0}
HEADS = ("bev", "front")
VIEW_TRANSFORMS = ("learned", "ipm", "lift", "none")
OUTPUT_CHANNELS = ("moving", "static")  # two independent logits, for the paper's weighted binary cross-entropy
STRIDES = (2, 4, 8, 16, 32)  # of the encoder's five feature maps, the decoder's skips


# ---------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ModelConfig:
    """Everything that decides the network's shape; stored in every checkpoint."""

    motion: str = "flow"  # "flow" (u, v), "rgb_prev" (the previous frame), "none" (RGB only, an ablation)
    head: str = "bev"  # "bev": logits on the grid; "front": logits in the image plane (the IPM baseline)
    view_transform: str = "learned"  # head "bev": "learned" | "ipm" | "lift"; head "front": "none"
    input_size: tuple[int, int] = (832, 256)  # (width, height) the frames are resized to
    grid: BEVGrid = field(default_factory=BEVGrid)
    camera_height: float = KITTI_CAMERA_HEIGHT  # metres above the road (ipm, lift)
    pitch: float = 0.0  # radians, positive = camera tilted down towards the road (ipm, lift)
    encoder_width: int = 64  # ResNet18's widths are w, w, 2w, 4w, 8w; ImageNet weights need torchvision's 64
    decoder_widths: tuple[int, int, int, int, int] = (256, 128, 64, 32, 16)  # of the conv before each upsampling
    lift_depth_bins: int = 32  # lift: depth bins along each pixel's ray

    def __post_init__(self) -> None:
        # Lists from JSON or YAML become tuples, so that equal configurations compare equal.
        object.__setattr__(self, "input_size", tuple(self.input_size))
        object.__setattr__(self, "decoder_widths", tuple(self.decoder_widths))
        if self.motion not in MOTION_CHANNELS:
            raise ConfigError(f"motion input {self.motion!r} is not one of {', '.join(MOTION_CHANNELS)}")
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
        if self.lift_depth_bins < 2:
            raise ConfigError(f"lift depth bins {self.lift_depth_bins} must be at least 2")

    @property
    def motion_channels(self) -> int:
        return MOTION_CHANNELS[self.motion]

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


# ---------------------------------------------------------------------------- encoder


def conv3x3(in_channels: int, out_channels: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock, with its parameter names (conv1, bn1, conv2, bn2, downsample.0/1)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv3x3(in_channels, out_channels, stride)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(out_channels, out_channels)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Encoder(nn.Module):
    """ResNet18 without its classifier, returning the maps at strides 2, 4, 8, 16, 32.

    Parameter names are those of torchvision's ``resnet18`` (conv1, bn1,
    layer1.0.conv1, ..., layer4.1.bn2), so its state dict, less ``fc``, loads
    as it is.
    """

    def __init__(self, in_channels: int = 3, width: int = 64):
        super().__init__()
        self.widths = (width, width, 2 * width, 4 * width, 8 * width)
        self.conv1 = nn.Conv2d(in_channels, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = nn.Sequential(BasicBlock(width, width), BasicBlock(width, width))
        self.layer2 = nn.Sequential(BasicBlock(width, 2 * width, 2), BasicBlock(2 * width, 2 * width))
        self.layer3 = nn.Sequential(BasicBlock(2 * width, 4 * width, 2), BasicBlock(4 * width, 4 * width))
        self.layer4 = nn.Sequential(BasicBlock(4 * width, 8 * width, 2), BasicBlock(8 * width, 8 * width))

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.relu(self.bn1(self.conv1(x)))
        maps = [x]
        x = self.maxpool(x)
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            maps.append(x)
        return maps


# ---------------------------------------------------------------------------- fusion


class Fusion(nn.Module):
    """Concatenate the RGB and motion maps of one scale; a 1x1 conv mixes them back to the RGB width.

    Concatenation lets the network weigh appearance against motion per channel
    (a sum would fix the weights at 1:1); mixing back keeps the decoder as wide
    as for RGB alone.
    """

    def __init__(self, width: int):
        super().__init__()
        self.conv = nn.Conv2d(2 * width, width, 1, bias=False)
        self.bn = nn.BatchNorm2d(width)

    def forward(self, rgb: Tensor, motion: Tensor) -> Tensor:
        return F.relu(self.bn(self.conv(torch.cat([rgb, motion], dim=1))))


# ---------------------------------------------------------------------------- view transforms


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


# ---------------------------------------------------------------------------- decoder


class DecoderStage(nn.Module):
    """A 3x3 conv, then a 4x4 stride-2 transposed conv that doubles the size (kernel = 2 x stride: no checkerboard)."""

    def __init__(self, in_channels: int, width: int, out_channels: int, final: bool = False):
        super().__init__()
        self.conv = conv3x3(in_channels, width)
        self.bn = nn.BatchNorm2d(width)
        self.up = nn.ConvTranspose2d(width, out_channels, 4, stride=2, padding=1, bias=final)
        self.up_bn = None if final else nn.BatchNorm2d(out_channels)  # the final one gives the logits

    def forward(self, x: Tensor) -> Tensor:
        x = self.up(F.relu(self.bn(self.conv(x))))
        return x if self.up_bn is None else F.relu(self.up_bn(x))


class Decoder(nn.Module):
    """Five stages from stride 32 to stride 1; after each, crop to the stage's size and concatenate the skip."""

    def __init__(self, skip_widths: tuple[int, ...], widths: tuple[int, ...], out_channels: int):
        super().__init__()
        stages, in_channels = [], skip_widths[-1]
        for i, width in enumerate(widths):
            final = i == len(widths) - 1
            stages.append(DecoderStage(in_channels, width, out_channels if final else width, final))
            in_channels = width + (0 if final else skip_widths[-2 - i])
        self.stages = nn.ModuleList(stages)

    def forward(self, maps: list[Tensor], sizes: list[tuple[int, int]]) -> Tensor:
        """``maps`` at strides 2..32, ``sizes`` of the outputs at strides 16, 8, 4, 2, 1."""
        x = maps[-1]
        for i, (stage, (h, w)) in enumerate(zip(self.stages, sizes, strict=True)):
            x = stage(x)[..., :h, :w]  # doubling overshoots an odd size by one row or column
            if i < len(self.stages) - 1:
                x = torch.cat([x, maps[-2 - i]], dim=1)
        return x


# ---------------------------------------------------------------------------- the network


class BEVModNet(nn.Module):
    """``model(rgb, motion, P)`` -> logits (B, 2, rows, cols) on the BEV grid, or (B, 2, H, W) for head "front".

    rgb (B, 3, H, W) is normalised with ImageNet's mean and std; motion is
    (B, 2, H, W) flow in image sizes or (B, 3, H, W) the previous frame
    normalised like rgb, None for motion "none" (see `bevmod_model.inputs`); P
    (B, 3, 4) projects camera-2 points into the (W, H) input, used by the
    "ipm" and "lift" view transforms, ignored (may be None) by the others.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.rgb_encoder = ResNet18Encoder(3, config.encoder_width)
        widths = self.rgb_encoder.widths
        self.motion_encoder: ResNet18Encoder | None = None
        self.fusion: nn.ModuleList | None = None
        if config.motion != "none":
            self.motion_encoder = ResNet18Encoder(config.motion_channels, config.encoder_width)
            self.fusion = nn.ModuleList(Fusion(w) for w in widths)
        self.view_transform = make_view_transform(config, widths)
        self.decoder = Decoder(widths, config.decoder_widths, len(OUTPUT_CHANNELS))
        self.output_sizes = [downsampled(config.output_size, stride) for stride in (16, 8, 4, 2, 1)]
        for module in self.modules():
            if isinstance(module, nn.Conv2d):  # torchvision's ResNet initialisation
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, rgb: Tensor, motion: Tensor | None = None, P: Tensor | None = None) -> Tensor:
        self.check_inputs(rgb, motion, P)
        maps = self.rgb_encoder(rgb)
        if self.motion_encoder is not None and self.fusion is not None:
            maps = [fuse(a, m) for fuse, a, m in zip(self.fusion, maps, self.motion_encoder(motion), strict=True)]
        maps = self.view_transform(maps, P)
        return self.decoder(maps, self.output_sizes)

    def check_inputs(self, rgb: Tensor, motion: Tensor | None, P: Tensor | None) -> None:
        """Shape errors here are bugs in the caller; say what was expected rather than fail deep inside a conv."""
        width, height = self.config.input_size
        if rgb.ndim != 4 or rgb.shape[1] != 3 or tuple(rgb.shape[-2:]) != (height, width):
            raise ValueError(f"rgb must be (B, 3, {height}, {width}) for input size {width}x{height}, got {rgb.shape}")
        expected = (rgb.shape[0], self.config.motion_channels, height, width)
        if self.config.motion == "none":
            if motion is not None:
                raise ValueError("this network has no motion input (motion 'none'); pass motion=None")
        elif motion is None or tuple(motion.shape) != expected:
            got = None if motion is None else tuple(motion.shape)
            raise ValueError(f"motion {self.config.motion!r} must be {expected}, got {got}")
        if self.config.view_transform in ("ipm", "lift") and (P is None or tuple(P.shape) != (rgb.shape[0], 3, 4)):
            got = None if P is None else tuple(P.shape)
            raise ValueError(f"view transform {self.config.view_transform!r} needs P ({rgb.shape[0]}, 3, 4), got {got}")


def build_model(config: ModelConfig) -> BEVModNet:
    return BEVModNet(config)


# ---------------------------------------------------------------------------- ImageNet weights


def load_imagenet(model: BEVModNet, path: str | Path) -> None:
    """Initialise both encoders from a torchvision ``resnet18`` state-dict file (e.g. ``resnet18-f37072fd.pth``).

    The RGB encoder, and an "rgb_prev" motion encoder, take the weights as
    they are. The flow encoder's first conv gets the mean of the RGB filters
    over their three input channels for each of u and v, times 3/2 (see
    `adapt_first_conv`). ``fc`` is ignored; nothing is downloaded.
    """
    if model.config.encoder_width != 64:
        raise ConfigError(
            f"ImageNet weights need encoder_width 64 (torchvision's resnet18), this model has {model.config.encoder_width}"
        )
    state = read_resnet18_state_dict(Path(path), model.rgb_encoder)
    model.rgb_encoder.load_state_dict(state, strict=False)
    if model.motion_encoder is not None:
        motion_state = dict(state)
        motion_state["conv1.weight"] = adapt_first_conv(state["conv1.weight"], model.config.motion_channels)
        model.motion_encoder.load_state_dict(motion_state, strict=False)


def adapt_first_conv(weight: Tensor, in_channels: int) -> Tensor:
    """An RGB first-conv weight (out, 3, k, k) for ``in_channels`` inputs; 3 channels keep it as it is.

    Otherwise each channel gets the RGB filters' mean over R, G, B (the
    cross-modality initialisation of Wang et al., TSN, ECCV 2016: flow has no
    colour, but the ImageNet filters' spatial patterns still detect edges and
    blobs in a flow field), times 3 / in_channels so that the filter's total
    weight, its response to an input equal on every channel, is that of the
    RGB filter (timm's ``adapt_input_conv`` scales the same way).
    """
    if in_channels == weight.shape[1]:
        return weight
    return weight.mean(dim=1, keepdim=True).repeat(1, in_channels, 1, 1) * (weight.shape[1] / in_channels)


def read_resnet18_state_dict(path: Path, encoder: ResNet18Encoder) -> dict[str, Tensor]:
    """The tensors of a torchvision resnet18 state-dict file that ``encoder`` takes, checked against its names and shapes.

    ``fc.*`` is left out; ``num_batches_tracked`` may be absent (the old
    model-zoo files have none).
    """
    hint = "expected a torchvision resnet18 state dict, e.g. torch.save(resnet18(weights='DEFAULT').state_dict(), path)"
    if not path.is_file():
        raise InputError("ImageNet weights file does not exist", path, hint=hint)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError) as exc:
        raise InputError(
            f"not a readable torch file ({type(exc).__name__}: {str(exc)[:80]})", path, hint=hint
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise InputError("not a state dict (a dict of tensors)", path, hint=hint)
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    wanted = encoder.state_dict()
    missing = [k for k in wanted if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in wanted]
    misshapen = [
        f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}"
        for k, v in wanted.items()
        if k in state and (state[k].shape != v.shape)
    ]
    if missing or unexpected or misshapen:
        problems = {"missing": missing, "unexpected": unexpected, "wrong shape": misshapen}
        text = "; ".join(
            f"{what}: {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''}" for what, keys in problems.items() if keys
        )
        raise InputError(f"not a resnet18 state dict ({text})", path, hint=hint)
    return state
