"""BEV-MODNet: two ResNet18 encoders (RGB, motion) fused at every scale, decoded onto the BEV grid.

::

    rgb    (B, 3, H, W)   ─ ResNet18 ─▶ maps at strides 2, 4, 8, 16, 32 ─┐
                                                                       ├─ fusion: concat + 1x1 conv, per scale
    motion (B, 2|3, H, W) ─ ResNet18 ─▶ maps at strides 2, 4, 8, 16, 32 ─┘
                                   │
                                   ▼  view transform, per scale (`bevmod_model.views`): image plane ─▶ BEV grid
                                   ▼  decoder: 5 x [3x3 conv ─ 4x4 transposed conv, x2], skips concatenated
    logits (B, 2, rows, cols), or (B, 2, H, W) for head "front"; channel 0 moving, 1 static

Read top to bottom: the encoder, fusion, the decoder, the network. The
configuration is `bevmod_model.config`, ImageNet initialisation `bevmod_model.imagenet`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor, nn

from bevmod_model.config import OUTPUT_CHANNELS, ModelConfig, downsampled
from bevmod_model.views import LiftSplat, make_view_transform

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

    def forward(
        self, rgb: Tensor, motion: Tensor | None = None, P: Tensor | None = None, with_depth: bool = False
    ) -> Tensor | tuple[Tensor, Tensor | None]:
        """Logits; with ``with_depth``, also the depth logits (B, D, H/4, W/4) of view transform "lift" (else None)."""
        self.check_inputs(rgb, motion, P)
        maps = self.rgb_encoder(rgb)
        if self.motion_encoder is not None and self.fusion is not None:
            maps = [fuse(a, m) for fuse, a, m in zip(self.fusion, maps, self.motion_encoder(motion), strict=True)]
        depth_logits = None
        if isinstance(self.view_transform, LiftSplat):
            maps, depth_logits = self.view_transform(maps, P)
        else:
            maps = self.view_transform(maps, P)
        logits = self.decoder(maps, self.output_sizes)
        return (logits, depth_logits) if with_depth else logits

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
