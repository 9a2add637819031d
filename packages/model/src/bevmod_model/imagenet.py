"""ImageNet initialisation: both encoders from a torchvision ``resnet18`` state-dict file the user supplies.

Nothing is downloaded; without a file, training starts from scratch and says so.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch
from torch import Tensor

from bevmod_core.errors import ConfigError, InputError
from bevmod_model.model import BEVModNet, ResNet18Encoder


def load_imagenet(model: BEVModNet, path: str | Path) -> None:
    """Initialise both encoders from a torchvision ``resnet18`` state-dict file (e.g. ``resnet18-f37072fd.pth``).

    The RGB encoder, and an "rgb_prev" motion encoder, take the weights as
    they are. The flow encoder's first conv gets the mean of the RGB filters
    over their three input channels for each of u and v, times 3/2 (see
    `adapt_first_conv`). ``fc`` is ignored; nothing is downloaded.
    """
    path = Path(path)
    state = read_state_dict(path)  # a bad or unsafe file is refused first, whatever the model
    if model.config.encoder_width != 64:
        raise ConfigError(
            f"ImageNet weights need encoder_width 64 (torchvision's resnet18), this model has "
            f"{model.config.encoder_width}",
            path,
            hint="train the paper preset with --pretrained, or the tiny preset without it",
        )
    state = checked_resnet18(state, path, model.rgb_encoder)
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


HINT = "expected a torchvision resnet18 state dict, e.g. torch.save(resnet18(weights='DEFAULT').state_dict(), path)"


def read_resnet18_state_dict(path: Path, encoder: ResNet18Encoder) -> dict[str, Tensor]:
    """The tensors of a torchvision resnet18 state-dict file that ``encoder`` takes, checked against its names and shapes.

    ``fc.*`` is left out; ``num_batches_tracked`` may be absent (the old
    model-zoo files have none).
    """
    return checked_resnet18(read_state_dict(path), path, encoder)


def read_state_dict(path: Path) -> dict[str, Tensor]:
    """A file of tensors by name, loaded with ``weights_only=True`` (a pickle that would run code is refused)."""
    if not path.is_file():
        raise InputError("ImageNet weights file does not exist", path, hint=HINT)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError) as exc:
        raise InputError(
            f"not a readable torch file ({type(exc).__name__}: {str(exc)[:80]})", path, hint=HINT
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise InputError("not a state dict (a dict of tensors)", path, hint=HINT)
    return state


def checked_resnet18(state: dict[str, Tensor], path: Path, encoder: ResNet18Encoder) -> dict[str, Tensor]:
    """``state`` without ``fc.*``, refused unless its names and shapes are ``encoder``'s."""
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
        raise InputError(f"not a resnet18 state dict ({text})", path, hint=HINT)
    return state
