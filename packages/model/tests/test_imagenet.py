"""ImageNet weights: a state dict with torchvision's resnet18 names and shapes loads into both encoders."""

import pytest
import torch

from bevmod_core.errors import ConfigError, InputError
from bevmod_model import ModelConfig, build_model, load_imagenet

from .helpers import light_config


def torchvision_resnet18_shapes() -> dict[str, tuple[int, ...]]:
    """Names and shapes of ``torchvision.models.resnet18().state_dict()``, from torchvision's resnet.py.

    conv1 (7x7, stride 2), bn1, then layer1..layer4 of two BasicBlocks each
    (conv1, bn1, conv2, bn2; the first block of layers 2-4 adds a 1x1
    ``downsample`` conv and BatchNorm), and ``fc`` to 1000 classes.
    """
    shapes: dict[str, tuple[int, ...]] = {"conv1.weight": (64, 3, 7, 7)}

    def batchnorm(name: str, channels: int) -> None:
        for tensor in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{name}.{tensor}"] = (channels,)
        shapes[f"{name}.num_batches_tracked"] = ()

    batchnorm("bn1", 64)
    in_channels = 64
    for layer, channels in zip((1, 2, 3, 4), (64, 128, 256, 512), strict=True):
        for block in (0, 1):
            name = f"layer{layer}.{block}"
            block_in = in_channels if block == 0 else channels
            shapes[f"{name}.conv1.weight"] = (channels, block_in, 3, 3)
            batchnorm(f"{name}.bn1", channels)
            shapes[f"{name}.conv2.weight"] = (channels, channels, 3, 3)
            batchnorm(f"{name}.bn2", channels)
            if block == 0 and layer > 1:
                shapes[f"{name}.downsample.0.weight"] = (channels, block_in, 1, 1)
                batchnorm(f"{name}.downsample.1", channels)
        in_channels = channels
    shapes["fc.weight"] = (1000, 512)
    shapes["fc.bias"] = (1000,)
    return shapes


def test_the_canonical_list_is_torchvisions_resnet18():
    shapes = torchvision_resnet18_shapes()
    assert len(shapes) == 122
    learned = [s for name, s in shapes.items() if not name.endswith(("running_mean", "running_var", "tracked"))]
    assert sum(torch.Size(s).numel() for s in learned) == 11_689_512  # torchvision's documented parameter count


def write_state_dict(path, drop=(), change=None):
    gen = torch.Generator().manual_seed(0)
    state = {}
    for name, shape in torchvision_resnet18_shapes().items():
        if name in drop:
            continue
        if name.endswith("num_batches_tracked"):
            state[name] = torch.tensor(123)
        elif name.endswith("running_var"):
            state[name] = torch.rand(shape, generator=gen) + 0.5
        else:
            state[name] = torch.randn(shape, generator=gen)
    state.update(change or {})
    torch.save(state, path)
    return state


@pytest.mark.parametrize("motion", ["flow", "rgb_prev", "none"])
def test_torchvision_state_dict_loads_into_both_encoders(tmp_path, motion):
    path = tmp_path / "resnet18.pth"
    state = write_state_dict(path)
    model = build_model(ModelConfig(motion=motion))
    load_imagenet(model, path)
    encoders = [model.rgb_encoder] + ([model.motion_encoder] if motion != "none" else [])
    for encoder in encoders:
        loaded = encoder.state_dict()
        assert set(loaded) == set(state) - {"fc.weight", "fc.bias"}
        for name, tensor in loaded.items():
            if not (encoder is model.motion_encoder and name == "conv1.weight"):
                assert torch.equal(tensor, state[name]), name
    if motion == "flow":
        rgb_filters = state["conv1.weight"]
        flow_filters = model.motion_encoder.conv1.weight.detach()
        assert flow_filters.shape == (64, 2, 7, 7)
        expected = rgb_filters.mean(dim=1) * 1.5
        assert torch.allclose(flow_filters[:, 0], expected) and torch.allclose(flow_filters[:, 1], expected)
        assert torch.allclose(flow_filters.sum(dim=1), rgb_filters.sum(dim=1), atol=1e-5)  # total weight kept
    if motion == "rgb_prev":
        assert torch.equal(model.motion_encoder.conv1.weight, state["conv1.weight"])


def test_the_old_model_zoo_files_without_num_batches_tracked_load(tmp_path):
    path = tmp_path / "resnet18-5c106cde.pth"
    tracked = [name for name in torchvision_resnet18_shapes() if name.endswith("num_batches_tracked")]
    state = write_state_dict(path, drop=tracked)
    model = build_model(ModelConfig())
    load_imagenet(model, path)
    assert torch.equal(model.motion_encoder.layer3[0].downsample[0].weight, state["layer3.0.downsample.0.weight"])


@pytest.mark.parametrize(
    ("drop", "change", "message"),
    [
        (("layer4.1.bn2.weight",), None, "missing: layer4.1.bn2.weight"),
        ((), {"layer5.0.conv1.weight": torch.zeros(1)}, "unexpected: layer5.0.conv1.weight"),
        ((), {"layer1.0.conv1.weight": torch.zeros(32, 64, 3, 3)}, "wrong shape: layer1.0.conv1.weight"),
    ],
)
def test_other_state_dicts_are_refused_naming_what_is_wrong(tmp_path, drop, change, message):
    path = tmp_path / "weights.pth"
    write_state_dict(path, drop, change)
    with pytest.raises(InputError, match=message):
        load_imagenet(build_model(ModelConfig(motion="none")), path)


def test_unreadable_or_absent_weight_files_are_input_errors(tmp_path):
    model = build_model(ModelConfig(motion="none"))
    with pytest.raises(InputError, match="does not exist"):
        load_imagenet(model, tmp_path / "absent.pth")
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="not a readable torch file"):
        load_imagenet(model, garbage)


def test_imagenet_weights_need_torchvisions_width_and_the_file_is_checked_first(tmp_path):
    narrow = build_model(light_config())
    weights = tmp_path / "weights.pth"
    write_state_dict(weights, (), None)
    with pytest.raises(ConfigError, match=r"weights.pth: ImageNet weights need encoder_width 64"):
        load_imagenet(narrow, weights)
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match=r"garbage\.pth: not a readable torch file"):  # the file's fault comes first
        load_imagenet(narrow, garbage)
