"""RAFT (Teed and Deng, "RAFT: Recurrent All-Pairs Field Transforms for Optical Flow", ECCV 2020), for inference.

Both sizes of the paper: ``small`` (bottleneck encoders, a 3x3 convolutional
GRU, radius-3 lookups, bilinear upsampling) and ``large`` (residual encoders,
a separable GRU, radius-4 lookups, learned convex upsampling). The network
computes what the authors' code computes in its test mode and loads their
weights in either of the two namings users have (`load_weights`): the
authors' release (princeton-vl/RAFT, keys ``module.fnet...`` from
DataParallel) and torchvision's ``raft_small`` / ``raft_large``. Nothing is
downloaded; torch is imported only by this module.
"""

from __future__ import annotations

import contextlib
import hashlib
import pickle
import re
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)
from torch import Tensor, nn

from bevmod_core.errors import ConfigError, InputError

MIN_SIDE = 128  # the coarsest correlation level (1/64) must keep two cells per side for its bilinear lookup


@dataclass(frozen=True)
class RaftSize:
    """One of the paper's two networks."""

    name: str
    block: str  # "bottleneck" or "residual"
    widths: tuple[int, int, int, int]  # stem, layer1, layer2, layer3 channels of both encoders
    feature_dim: int
    hidden: int  # GRU state; the context encoder gives hidden + context channels
    context: int
    context_norm: str
    radius: int
    corr_layers: tuple[int, ...]
    flow_layers: tuple[int, int]
    motion_out: int  # motion features, the flow's two channels included
    separable_gru: bool
    head_hidden: int
    convex_upsampling: bool


LEVELS = 4
SIZES = {
    "small": RaftSize("small", "bottleneck", (32, 32, 64, 96), 128, 96, 64, "none", 3, (96,), (64, 32), 82, False,
                      128, False),
    "large": RaftSize("large", "residual", (64, 64, 96, 128), 256, 128, 128, "batch", 4, (256, 192), (128, 64),
                      128, True, 256, True),
}  # fmt: skip


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "instance":
        return nn.InstanceNorm2d(channels)  # no affine parameters, as trained
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    return nn.Identity()


class _Residual(nn.Module):
    def __init__(self, cin: int, cout: int, norm: str, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1)
        self.norm1 = _norm(norm, cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)
        self.norm2 = _norm(norm, cout)
        self.downsample = (
            None if stride == 1 else nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), _norm(norm, cout))
        )

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        return F.relu((x if self.downsample is None else self.downsample(x)) + y)


class _Bottleneck(nn.Module):
    def __init__(self, cin: int, cout: int, norm: str, stride: int):
        super().__init__()
        mid = cout // 4
        self.conv1 = nn.Conv2d(cin, mid, 1)
        self.norm1 = _norm(norm, mid)
        self.conv2 = nn.Conv2d(mid, mid, 3, stride=stride, padding=1)
        self.norm2 = _norm(norm, mid)
        self.conv3 = nn.Conv2d(mid, cout, 1)
        self.norm3 = _norm(norm, cout)
        self.downsample = (
            None if stride == 1 else nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), _norm(norm, cout))
        )

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        y = F.relu(self.norm3(self.conv3(y)))
        return F.relu((x if self.downsample is None else self.downsample(x)) + y)


class _Encoder(nn.Module):
    """Image to 1/8 resolution: a stride-2 7x7 stem, three stages of two blocks (strides 1, 2, 2), a 1x1 projection."""

    def __init__(self, size: RaftSize, out_dim: int, norm: str):
        super().__init__()
        block = _Bottleneck if size.block == "bottleneck" else _Residual
        stem, *stages = size.widths
        self.conv1 = nn.Conv2d(3, stem, 7, stride=2, padding=3)
        self.norm1 = _norm(norm, stem)
        w1, w2, w3 = stages
        self.layer1 = nn.Sequential(block(stem, w1, norm, 1), block(w1, w1, norm, 1))
        self.layer2 = nn.Sequential(block(w1, w2, norm, 2), block(w2, w2, norm, 1))
        self.layer3 = nn.Sequential(block(w2, w3, norm, 2), block(w3, w3, norm, 1))
        self.conv2 = nn.Conv2d(w3, out_dim, 1)

    def forward(self, x: Tensor) -> Tensor:
        x = F.relu(self.norm1(self.conv1(x)))
        return self.conv2(self.layer3(self.layer2(self.layer1(x))))


class _MotionEncoder(nn.Module):
    def __init__(self, size: RaftSize):
        super().__init__()
        corr_channels = LEVELS * (2 * size.radius + 1) ** 2
        self.convc1 = nn.Conv2d(corr_channels, size.corr_layers[0], 1)
        if len(size.corr_layers) == 2:
            self.convc2 = nn.Conv2d(size.corr_layers[0], size.corr_layers[1], 3, padding=1)
        self.convf1 = nn.Conv2d(2, size.flow_layers[0], 7, padding=3)
        self.convf2 = nn.Conv2d(size.flow_layers[0], size.flow_layers[1], 3, padding=1)
        self.conv = nn.Conv2d(size.corr_layers[-1] + size.flow_layers[1], size.motion_out - 2, 3, padding=1)

    def forward(self, flow: Tensor, corr: Tensor) -> Tensor:
        cor = F.relu(self.convc1(corr))
        if hasattr(self, "convc2"):
            cor = F.relu(self.convc2(cor))
        flo = F.relu(self.convf2(F.relu(self.convf1(flow))))
        return torch.cat([F.relu(self.conv(torch.cat([cor, flo], dim=1))), flow], dim=1)


def _gru_step(h: Tensor, x: Tensor, convz: nn.Conv2d, convr: nn.Conv2d, convq: nn.Conv2d) -> Tensor:
    hx = torch.cat([h, x], dim=1)
    z = torch.sigmoid(convz(hx))
    r = torch.sigmoid(convr(hx))
    q = torch.tanh(convq(torch.cat([r * h, x], dim=1)))
    return (1 - z) * h + z * q


class _ConvGRU(nn.Module):
    def __init__(self, hidden: int, inputs: int):
        super().__init__()
        self.convz, self.convr, self.convq = (nn.Conv2d(hidden + inputs, hidden, 3, padding=1) for _ in range(3))

    def forward(self, h: Tensor, x: Tensor) -> Tensor:
        return _gru_step(h, x, self.convz, self.convr, self.convq)


class _SepConvGRU(nn.Module):
    """A 1x5 GRU step then a 5x1 one: the large model's wider receptive field at the cost of a 3x3 one."""

    def __init__(self, hidden: int, inputs: int):
        super().__init__()
        self.convz1, self.convr1, self.convq1 = (
            nn.Conv2d(hidden + inputs, hidden, (1, 5), padding=(0, 2)) for _ in range(3)
        )
        self.convz2, self.convr2, self.convq2 = (
            nn.Conv2d(hidden + inputs, hidden, (5, 1), padding=(2, 0)) for _ in range(3)
        )

    def forward(self, h: Tensor, x: Tensor) -> Tensor:
        h = _gru_step(h, x, self.convz1, self.convr1, self.convq1)
        return _gru_step(h, x, self.convz2, self.convr2, self.convq2)


class _FlowHead(nn.Module):
    def __init__(self, hidden: int, width: int):
        super().__init__()
        self.conv1 = nn.Conv2d(hidden, width, 3, padding=1)
        self.conv2 = nn.Conv2d(width, 2, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv2(F.relu(self.conv1(x)))


class _UpdateBlock(nn.Module):
    def __init__(self, size: RaftSize):
        super().__init__()
        self.encoder = _MotionEncoder(size)
        gru = _SepConvGRU if size.separable_gru else _ConvGRU
        self.gru = gru(size.hidden, size.motion_out + size.context)
        self.flow_head = _FlowHead(size.hidden, size.head_hidden)
        if size.convex_upsampling:
            self.mask = nn.Sequential(nn.Conv2d(size.hidden, 256, 3, padding=1), nn.ReLU(), nn.Conv2d(256, 64 * 9, 1))

    def forward(self, net: Tensor, inp: Tensor, corr: Tensor, flow: Tensor) -> tuple[Tensor, Tensor]:
        net = self.gru(net, torch.cat([inp, self.encoder(flow, corr)], dim=1))
        return net, self.flow_head(net)

    def upsampling_mask(self, net: Tensor) -> Tensor | None:
        # The 0.25 is the authors' (it scaled the branch's gradients in training); the weights expect it.
        return 0.25 * self.mask(net) if hasattr(self, "mask") else None


class RAFT(nn.Module):
    """The network: ``forward(image1, image2, iterations)`` -> flow (B, 2, H, W) in pixels, H and W multiples of 8."""

    def __init__(self, size: str | RaftSize = "small"):
        super().__init__()
        self.size = SIZES[size] if isinstance(size, str) else size
        s = self.size
        self.fnet = _Encoder(s, s.feature_dim, "instance")
        self.cnet = _Encoder(s, s.hidden + s.context, s.context_norm)
        self.update_block = _UpdateBlock(s)

    def forward(self, image1: Tensor, image2: Tensor, iterations: int = 12, dtype: torch.dtype | None = None) -> Tensor:
        """Flow from ``image1`` to ``image2`` (float RGB in 0..255, (B, 3, H, W)); ``dtype`` autocasts the convolutions."""
        s = self.size
        image1, image2 = 2 * (image1 / 255) - 1, 2 * (image2 / 255) - 1
        device = image1.device.type
        with _autocast(device, dtype):
            fmap1, fmap2 = self.fnet(torch.cat([image1, image2])).chunk(2)
            net, inp = self.cnet(image1).split([s.hidden, s.context], dim=1)
        pyramid = correlation_pyramid(fmap1.float(), fmap2.float())  # the volume stays float32, as trained
        net, inp = torch.tanh(net), F.relu(inp)
        b, _, h, w = fmap1.shape
        coords0 = _coords_grid(b, h, w, image1.device)
        coords1 = coords0.clone()
        for _ in range(iterations):
            corr = lookup(pyramid, coords1, s.radius)
            with _autocast(device, dtype):
                net, delta = self.update_block(net, inp, corr, coords1 - coords0)
            coords1 = coords1 + delta.float()
        with _autocast(device, dtype):
            mask = self.update_block.upsampling_mask(net)
        flow = coords1 - coords0
        if mask is None:
            return 8 * F.interpolate(flow, size=(8 * h, 8 * w), mode="bilinear", align_corners=True)
        return convex_upsample(flow, mask.float())


def _autocast(device: str, dtype: torch.dtype | None) -> contextlib.AbstractContextManager[object]:
    """Convolutions in ``dtype`` (None: float32 throughout)."""
    return contextlib.nullcontext() if dtype is None else torch.autocast(device, dtype=dtype)


def _coords_grid(batch: int, height: int, width: int, device: torch.device) -> Tensor:
    """(B, 2, H, W): x then y of every cell."""
    ys, xs = torch.meshgrid(
        torch.arange(height, device=device, dtype=torch.float32),
        torch.arange(width, device=device, dtype=torch.float32),
        indexing="ij",
    )
    return torch.stack([xs, ys]).expand(batch, 2, height, width).clone()


def correlation_pyramid(fmap1: Tensor, fmap2: Tensor) -> list[Tensor]:
    """All-pairs correlation (B*H*W, 1, H, W), scaled by 1/sqrt(C), then average-pooled over the second image."""
    b, c, h, w = fmap1.shape
    corr = torch.matmul(fmap1.reshape(b, c, h * w).transpose(1, 2), fmap2.reshape(b, c, h * w)) / c**0.5
    level = corr.reshape(b * h * w, 1, h, w)
    pyramid = [level]
    for _ in range(LEVELS - 1):
        level = F.avg_pool2d(level, 2, stride=2)
        pyramid.append(level)
    return pyramid


def lookup(pyramid: list[Tensor], coords: Tensor, radius: int) -> Tensor:
    """The correlations in a (2r+1)^2 window around each cell's current match, at every level: (B, L*(2r+1)^2, H, W)."""
    b, _, h, w = coords.shape
    side = 2 * radius + 1
    d = torch.linspace(-radius, radius, side, device=coords.device)
    # The offset added to x varies along the window's first axis and the one added to y along its second, as in the
    # authors' code (and torchvision's): the motion encoder's weights were trained on the channels in this order.
    delta = torch.stack(torch.meshgrid(d, d, indexing="ij"), dim=-1).view(1, side, side, 2)
    centre = coords.permute(0, 2, 3, 1).reshape(b * h * w, 1, 1, 2)
    sampled = []
    for index, corr in enumerate(pyramid):
        points = centre / 2**index + delta
        height, width = corr.shape[-2:]
        grid = torch.cat([2 * points[..., :1] / (width - 1) - 1, 2 * points[..., 1:] / (height - 1) - 1], dim=-1)
        sampled.append(F.grid_sample(corr, grid, align_corners=True).view(b, h, w, -1))
    return torch.cat(sampled, dim=-1).permute(0, 3, 1, 2)


def convex_upsample(flow: Tensor, mask: Tensor) -> Tensor:
    """Flow at 1/8 to full resolution: each fine pixel a softmax-weighted mix of its coarse cell's 3x3 neighbours."""
    b, _, h, w = flow.shape
    weights = mask.view(b, 1, 9, 8, 8, h, w).softmax(dim=2)
    neighbours = F.unfold(8 * flow, (3, 3), padding=1).view(b, 2, 9, 1, 1, h, w)
    fine = (weights * neighbours).sum(dim=2)  # (B, 2, 8, 8, H, W)
    return fine.permute(0, 1, 4, 2, 5, 3).reshape(b, 2, 8 * h, 8 * w)


def padding(height: int, width: int) -> tuple[int, int, int, int]:
    """(left, right, top, bottom) that make a frame a multiple of 8 (and at least MIN_SIDE) per side, centred."""
    pad_h = max(MIN_SIDE, -(-height // 8) * 8) - height
    pad_w = max(MIN_SIDE, -(-width // 8) * 8) - width
    return pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2


def pad(images: Tensor) -> tuple[Tensor, tuple[int, int, int, int]]:
    """Images (B, 3, H, W) replicate-padded by `padding`, and the padding, for `unpad`."""
    amounts = padding(*images.shape[-2:])
    return (F.pad(images, amounts, mode="replicate") if any(amounts) else images), amounts


def unpad(field: Tensor, amounts: tuple[int, int, int, int]) -> Tensor:
    left, right, top, bottom = amounts
    return field[..., top : field.shape[-2] - bottom, left : field.shape[-1] - right]


def correlation_bytes(height: int, width: int) -> int:
    """Bytes of one pair's float32 correlation pyramid at this padded size: what bounds a batch's memory."""
    cells = (height // 8) * (width // 8)
    return int(cells * cells * 4 * sum(4.0**-level for level in range(LEVELS)))


# --- weights --------------------------------------------------------------------------------------------------------

# torchvision's names to the authors' (this network's), in order; the GRU's are size-dependent and handled apart.
_TORCHVISION = [
    (r"^feature_encoder\.", "fnet."),
    (r"^context_encoder\.", "cnet."),
    (r"^(fnet|cnet)\.convnormrelu\.0\.", r"\1.conv1."),
    (r"^(fnet|cnet)\.convnormrelu\.1\.", r"\1.norm1."),
    (r"^(fnet|cnet)\.conv\.", r"\1.conv2."),
    (r"\.convnormrelu(\d)\.0\.", r".conv\1."),
    (r"\.convnormrelu(\d)\.1\.", r".norm\1."),
    (r"^update_block\.motion_encoder\.convcorr(\d)\.0\.", r"update_block.encoder.convc\1."),
    (r"^update_block\.motion_encoder\.convflow(\d)\.0\.", r"update_block.encoder.convf\1."),
    (r"^update_block\.motion_encoder\.conv\.0\.", "update_block.encoder.conv."),
    (r"^mask_predictor\.convrelu\.0\.", "update_block.mask.0."),
    (r"^mask_predictor\.conv\.", "update_block.mask.2."),
]
_TV_GRU = re.compile(r"^update_block\.recurrent_block\.convgru(\d)\.conv([zrq])\.")
# The authors' blocks register the shortcut's norm twice (as ``normN`` and as ``downsample.1``); one copy is kept.
_AUTHORS_SHORTCUT_NORM = re.compile(r"^(fnet|cnet)\.layer\d\.\d\.(norm3|norm4)\.")


@dataclass(frozen=True)
class Weights:
    """A weights file read into this network's naming: its size, the naming it had, its SHA-256."""

    state: dict[str, Tensor]
    size: str
    naming: str  # "authors" or "torchvision"
    sha256: str


def weights_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


EXPECTED = (
    "expected RAFT weights as a PyTorch state dict: the authors' release (raft-small.pth, raft-things.pth, "
    "raft-kitti.pth; keys module.fnet..., module.update_block...) or torchvision's raft_small / raft_large "
    "(keys feature_encoder..., update_block...)"
)


def load_weights(path: str | Path) -> Weights:
    """Read a weights file in either naming; a file that is neither (or unreadable, or truncated) is refused in one line."""
    path = Path(path)
    if not path.is_file():
        raise InputError("flow weights file does not exist", path, hint=EXPECTED)
    try:
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, OSError) as exc:
        why = " ".join(str(exc).split())[:160]
        raise InputError(
            f"cannot be read as a PyTorch file (truncated or not one: {why})", path, hint=EXPECTED
        ) from None
    if isinstance(loaded, Mapping) and isinstance(loaded.get("state_dict"), Mapping):
        loaded = loaded["state_dict"]  # a training checkpoint around the state dict
    if not isinstance(loaded, Mapping) or not all(isinstance(v, Tensor) for v in loaded.values()):
        raise InputError(f"holds a {type(loaded).__name__}, not a state dict of tensors", path, hint=EXPECTED)
    state, naming = to_authors_naming(dict(loaded))
    if naming is None:
        sample = ", ".join(list(loaded)[:3])
        raise InputError(f"is not RAFT weights in a known naming (keys {sample}, ...)", path, hint=EXPECTED)
    size = "large" if "update_block.mask.0.weight" in state else "small"
    model = RAFT(size)
    wanted = model.state_dict()
    missing = sorted(set(wanted) - set(state))
    unexpected = sorted(set(state) - set(wanted))
    wrong = sorted(k for k in set(wanted) & set(state) if wanted[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        problems = [f"{len(missing)} missing (e.g. {missing[0]})"] if missing else []
        problems += [f"{len(unexpected)} unknown (e.g. {unexpected[0]})"] if unexpected else []
        problems += [f"{len(wrong)} of other shapes (e.g. {wrong[0]})"] if wrong else []
        raise InputError(
            f"is not a RAFT {size} state dict in the {naming}' naming: {'; '.join(problems)} tensors", path,
            hint=EXPECTED,
        )  # fmt: skip
    return Weights(state, size, naming, weights_sha256(path))


def to_authors_naming(state: dict[str, Tensor]) -> tuple[dict[str, Tensor], str | None]:
    """A state dict in this network's naming, and the naming it came in ("authors", "torchvision"; None: neither)."""
    keys = [k.removeprefix("module.") for k in state]
    if any(k.startswith("fnet.") for k in keys):
        renamed = {k.removeprefix("module."): v for k, v in state.items()}
        shortcut = {k for k in renamed if _AUTHORS_SHORTCUT_NORM.match(k)}
        # Bottleneck blocks use norm3 for their third convolution and norm4 for the shortcut; residual ones norm3.
        bottleneck = any(k.endswith(".conv3.weight") for k in renamed)
        drop = {k for k in shortcut if (".norm4." in k) == bottleneck}
        return {k: v for k, v in renamed.items() if k not in drop}, "authors"
    if any(k.startswith("feature_encoder.") for k in keys):
        separable = any(k.startswith("update_block.recurrent_block.convgru2.") for k in keys)
        out = {}
        for key, value in state.items():
            key = key.removeprefix("module.")
            gru = _TV_GRU.match(key)
            if gru:
                suffix = gru[1] if separable else ""
                key = f"update_block.gru.conv{gru[2]}{suffix}." + key[gru.end() :]
            else:
                for pattern, replacement in _TORCHVISION:
                    key = re.sub(pattern, replacement, key)
            out[key] = value
        return out, "torchvision"
    return state, None


def to_torchvision_naming(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """This network's state dict in torchvision's naming (what `load_weights` maps back): for tests and users."""
    separable = any(k.startswith("update_block.gru.convz1.") for k in state)
    out = {}
    for key, value in state.items():
        new = key
        gru = re.match(r"^update_block\.gru\.conv([zrq])(\d?)\.", key)
        if gru:
            new = f"update_block.recurrent_block.convgru{gru[2] or 1}.conv{gru[1]}." + key[gru.end() :]
        else:
            for pattern, replacement in (
                (r"^(fnet|cnet)\.conv1\.", r"\1.convnormrelu.0."),
                (r"^(fnet|cnet)\.norm1\.", r"\1.convnormrelu.1."),
                (r"^(fnet|cnet)\.conv2\.", r"\1.conv."),
                (r"(layer\d\.\d)\.conv(\d)\.", r"\1.convnormrelu\2.0."),
                (r"(layer\d\.\d)\.norm(\d)\.", r"\1.convnormrelu\2.1."),
                (r"^fnet\.", "feature_encoder."),
                (r"^cnet\.", "context_encoder."),
                (r"^update_block\.encoder\.convc(\d)\.", r"update_block.motion_encoder.convcorr\1.0."),
                (r"^update_block\.encoder\.convf(\d)\.", r"update_block.motion_encoder.convflow\1.0."),
                (r"^update_block\.encoder\.conv\.", "update_block.motion_encoder.conv.0."),
                (r"^update_block\.mask\.0\.", "mask_predictor.convrelu.0."),
                (r"^update_block\.mask\.2\.", "mask_predictor.conv."),
            ):
                new = re.sub(pattern, replacement, new)
        out[new] = value
    assert separable == any("convgru2" in k for k in out)
    return out


# --- the flow backend -----------------------------------------------------------------------------------------------

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
DEFAULT_ITERATIONS = 12  # the authors' default; 24 or 32 (their benchmark settings) change RubberWhale's EPE by 1 %
BATCH_MEMORY = 3 << 28  # bytes of correlation pyramids per batch (768 MiB): two full KITTI pairs, eight at half size
MISSING_WEIGHTS = (
    "the raft backend needs its weights file: --weights FILE (the authors' raft-small.pth, raft-things.pth, "
    "raft-kitti.pth, or torchvision's raft_small / raft_large state dict)"
)


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise ConfigError(f"flow device must be auto, cpu or cuda, got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"flow device {device} asked for, but torch sees no CUDA device", hint="use --device cpu")
    return torch.device(device)


class RAFTFlow:
    """RAFT as a flow backend: ``params`` are its size, iterations, precision and the weights file's SHA-256.

    ``preset`` is the size, read from the weights file ("auto"); naming another size than the file holds is refused.
    ``weights_sha256``, when given (a flow cache's parameters), must be the file's. ``device``, ``batch`` and
    ``batch_memory`` decide where and how many pairs run at once, not the field, so they are not parameters.
    """

    name = "raft"
    PRESETS = ("auto", *SIZES)

    def __init__(
        self,
        preset: str = "auto",
        *,
        weights: str | Path | None = None,
        iterations: int = DEFAULT_ITERATIONS,
        precision: str = "fp32",
        weights_sha256: str | None = None,
        device: str = "auto",
        batch: int | None = None,
        batch_memory: int = BATCH_MEMORY,
    ):
        if preset not in self.PRESETS:
            raise ConfigError(f"backend 'raft' has no preset {preset!r}", hint=f"presets: {', '.join(self.PRESETS)}")
        if precision not in PRECISIONS:
            raise ConfigError(f"RAFT precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        if iterations < 1 or (batch is not None and batch < 1):
            raise ConfigError(f"RAFT needs iterations and batch of 1 or more, got {iterations} and {batch}")
        if weights is None:
            raise ConfigError(MISSING_WEIGHTS)
        path = Path(weights)
        if weights_sha256 is not None and not path.is_file():
            raise InputError(
                f"flow weights file does not exist; the flow cache was computed with weights of sha256 {weights_sha256}",
                path,
                hint="give the file with that digest (--flow-weights FILE for eval and predict)",
            )
        loaded = load_weights(path)
        if weights_sha256 is not None and loaded.sha256 != weights_sha256:
            raise InputError(
                f"flow weights have sha256 {loaded.sha256}, but the flow cache was computed with {weights_sha256}",
                path,
                hint="give the file the cache names (--flow-weights FILE for eval and predict)",
            )
        if preset not in ("auto", loaded.size):
            raise ConfigError(f"--preset {preset}, but {path} holds RAFT {loaded.size} weights")
        self.device = resolve_device(device)
        if precision == "fp16" and self.device.type == "cpu":
            raise ConfigError("RAFT precision fp16 needs a CUDA device", hint="on a CPU use fp32 (or bf16)")
        self.weights = loaded
        self.weights_path = path
        # Batches pay on a GPU; on a CPU a batch of pairs measured no faster than one pair at a time (docs/flow.md).
        self.batch = batch if batch is not None else (4 if self.device.type == "cuda" else 1)
        self.batch_memory = batch_memory
        self.max_workers = 1 if self.device.type == "cuda" else None  # one process drives a GPU
        self.precision, self.iterations = PRECISIONS[precision], int(iterations)
        self.params: dict[str, Any] = {
            "preset": loaded.size,
            "iterations": int(iterations),
            "precision": precision,
            "weights_sha256": loaded.sha256,
        }
        self._network: RAFT | None = None  # built on first use, so a parent process that only plans holds none

    @property
    def network(self) -> RAFT:
        if self._network is None:
            network = RAFT(self.weights.size)
            network.load_state_dict(self.weights.state)
            self._network = network.eval().to(self.device)
        return self._network

    def __call__(self, prev_rgb: np.ndarray, next_rgb: np.ndarray) -> np.ndarray:
        return self.flow_batch([prev_rgb], [next_rgb])[0]

    def flow_batch(self, prevs: Sequence[np.ndarray], nexts: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The fields of several pairs of one size (RGB uint8 (H, W, 3)), run ``batch`` at a time within the memory."""
        shapes = {image.shape for image in (*prevs, *nexts)}
        if len(shapes) != 1 or len(prevs) != len(nexts):
            raise ConfigError(f"a batch of flow pairs must be of one size and paired, got {sorted(shapes)}")
        (height, width, channels), *_ = shapes
        if channels != 3 or prevs[0].dtype != np.uint8:
            raise ConfigError(f"RAFT needs RGB uint8 images of shape (H, W, 3), got {prevs[0].dtype} {prevs[0].shape}")
        left, right, top, bottom = padding(height, width)
        per_pair = correlation_bytes(height + top + bottom, width + left + right)
        step = max(1, min(self.batch, self.batch_memory // per_pair))
        fields = []
        for start in range(0, len(prevs), step):
            fields += self._run(prevs[start : start + step], nexts[start : start + step])
        return fields

    def _run(self, prevs: Sequence[np.ndarray], nexts: Sequence[np.ndarray]) -> list[np.ndarray]:
        def tensor(images: Sequence[np.ndarray]) -> Tensor:
            return torch.from_numpy(np.stack(images)).to(self.device).permute(0, 3, 1, 2).float()

        with torch.inference_mode():
            image1, amounts = pad(tensor(prevs))
            image2, _ = pad(tensor(nexts))
            field = self.network(image1, image2, self.iterations, self.precision)
            out = unpad(field, amounts).permute(0, 2, 3, 1).float().cpu().numpy()
        return [np.ascontiguousarray(one) for one in out]
