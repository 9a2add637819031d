"""RAFT: its weights in both namings, on the real RubberWhale pair, padding, refused files, and the cache's identity."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from flow_frames import SlidingTexture

from bevmod_core.errors import BevmodError, ConfigError, InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_flow import FlowConfig, Shard, endpoint_error, flow_cache_from, read_flo
from bevmod_flow.raft import RAFT, load_weights, pad, padding, to_torchvision_naming, unpad

WEIGHTS = Path(__file__).resolve().parents[3].parent / "shared" / "flow-weights" / "raft-small.pth"
SHA256 = "c7d41b9cc88442bb8aa911dbb33086dac55a226394b142937ff22d5578717332"  # its README's


@pytest.fixture(scope="module")
def small_weights() -> Path:
    if not WEIGHTS.is_file():
        pytest.skip(f"the authors' small RAFT weights are not at {WEIGHTS} (see ../shared/flow-weights/README.md)")
    return WEIGHTS


def _raft(weights: Path | str, **options) -> FlowConfig:
    return FlowConfig(backend="raft", weights=str(weights), device="cpu", **options)


def _pair(size=(160, 96), shift=(2.0, -1.0)) -> tuple[np.ndarray, np.ndarray]:
    texture = SlidingTexture(size=size, shift=shift)
    drive = sorted(texture.drives)[0]
    return texture.image(drive, 1), texture.image(drive, 2)


def test_the_authors_file_is_recognised_by_its_keys(small_weights):
    weights = load_weights(small_weights)
    assert (weights.size, weights.naming, weights.sha256) == ("small", "authors", SHA256)
    assert sum(t.numel() for t in weights.state.values()) == 990_162  # the README's count


def test_both_namings_load_into_the_same_network_and_give_the_same_field(small_weights, tmp_path):
    renamed = tmp_path / "raft_small_torchvision.pth"
    torch.save(to_torchvision_naming(load_weights(small_weights).state), renamed)
    assert load_weights(renamed).naming == "torchvision"
    prev, nxt = _pair()
    authors = _raft(small_weights, params={"iterations": 4}).make_backend()
    torchvision = _raft(renamed, params={"iterations": 4}).make_backend()
    np.testing.assert_array_equal(authors(prev, nxt), torchvision(prev, nxt))
    assert authors.params["weights_sha256"] != torchvision.params["weights_sha256"]  # other files, other caches


def test_large_weights_in_both_namings_give_the_same_field(tmp_path):
    """The large network (no released file here): random weights saved as the authors' DataParallel file and as
    torchvision's state dict, batch-norm statistics away from their defaults so that the context norms count."""
    torch.manual_seed(0)
    network = RAFT("large")
    for module in network.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2)
    state = network.state_dict()
    # The authors' residual blocks register the shortcut's norm also as norm3: DataParallel saved both names.
    authors = {f"module.{k}": v for k, v in state.items()}
    authors |= {f"module.{k.replace('downsample.1.', 'norm3.')}": v for k, v in state.items() if "downsample.1." in k}
    torch.save(authors, tmp_path / "raft-things.pth")
    torch.save(to_torchvision_naming(state), tmp_path / "raft_large_C_T_V2.pth")
    loaded = [load_weights(tmp_path / name) for name in ("raft-things.pth", "raft_large_C_T_V2.pth")]
    assert [(w.size, w.naming) for w in loaded] == [("large", "authors"), ("large", "torchvision")]
    prev, nxt = _pair(size=(128, 128))
    fields = [_raft(tmp_path / name, params={"iterations": 2}).make_backend()(prev, nxt)
              for name in ("raft-things.pth", "raft_large_C_T_V2.pth")]  # fmt: skip
    np.testing.assert_array_equal(*fields)
    assert fields[0].shape == (128, 128, 2) and np.isfinite(fields[0]).all()


@pytest.mark.slow
def test_the_authors_small_weights_on_rubberwhale(small_weights, flow_sample):
    """What holds on this pair, with room for other library versions: RAFT small has fewer outliers (Fl-all) than
    DIS tuned and a lower EPE than DIS fast and Farneback, not than DIS medium and tuned (docs/flow.md)."""
    pair = [
        cv2.cvtColor(cv2.imread(str(flow_sample / "other-data/RubberWhale" / name)), cv2.COLOR_BGR2RGB)
        for name in ("frame10.png", "frame11.png")
    ]
    truth = read_flo(flow_sample / "other-gt-flow/RubberWhale/flow10.flo")
    raft = _raft(small_weights).make_backend()(*pair)
    dis_tuned, dis_fast, farneback = (
        FlowConfig(backend=b, preset=p).make_backend()(*pair)
        for b, p in (("dis", "tuned"), ("dis", "fast"), ("farneback", "opencv"))
    )

    def outliers(flow: np.ndarray) -> float:
        error = np.linalg.norm(flow - truth, axis=-1)
        known = np.abs(truth).max(axis=-1) < 1e9
        return float(np.mean((error[known] > 3) & (error[known] > 0.05 * np.linalg.norm(truth[known], axis=-1))))

    assert endpoint_error(raft, truth) < 0.35
    assert endpoint_error(raft, truth) < min(endpoint_error(dis_fast, truth), endpoint_error(farneback, truth))
    assert outliers(raft) < outliers(dis_tuned)


@pytest.mark.parametrize("shape", [(375, 1242), (33, 47), (129, 200), (188, 621), (8, 8)])
def test_padding_round_trips_odd_sizes(shape):
    images = torch.rand(2, 3, *shape)
    padded, amounts = pad(images)
    height, width = padded.shape[-2:]
    assert height % 8 == 0 and width % 8 == 0 and min(height, width) >= 128
    left, right, top, bottom = amounts
    assert abs(left - right) <= 1 and abs(top - bottom) <= 1  # centred
    assert torch.equal(unpad(padded, amounts), images)
    assert padding(*shape) == amounts


def test_an_odd_sized_pair_gets_a_field_of_its_own_size(small_weights):
    prev, nxt = _pair(size=(131, 77), shift=(3.0, 1.0))
    flow = _raft(small_weights, params={"iterations": 6}).make_backend()(prev, nxt)
    assert flow.shape == (77, 131, 2)
    inner = flow[20:-20, 20:-20].reshape(-1, 2)
    assert np.abs(np.median(inner, axis=0) - (3.0, 1.0)).max() < 0.5


@pytest.mark.slow
def test_a_batch_gives_the_fields_of_its_pairs_one_by_one(small_weights):
    pairs = [_pair(shift=(s, 0.5)) for s in (1.0, 2.5, -1.5)]
    backend = _raft(small_weights, params={"iterations": 3}, batch=2).make_backend()
    batched = backend.flow_batch([p for p, _ in pairs], [n for _, n in pairs])
    for (prev, nxt), field in zip(pairs, batched, strict=True):
        np.testing.assert_allclose(field, backend(prev, nxt), atol=1e-3)


def _one_line(error: BevmodError) -> str:
    line = error.one_line()
    assert "\n" not in line
    return line


def test_a_truncated_or_foreign_weights_file_is_refused_in_one_line(small_weights, tmp_path):
    truncated = tmp_path / "raft-small.pth"
    truncated.write_bytes(small_weights.read_bytes()[: small_weights.stat().st_size // 2])
    foreign = tmp_path / "resnet.pth"
    torch.save({"conv1.weight": torch.zeros(8, 3, 3, 3), "fc.bias": torch.zeros(10)}, foreign)
    partial = tmp_path / "raft-partial.pth"
    state = torch.load(small_weights, map_location="cpu", weights_only=True)
    torch.save({k: v for k, v in state.items() if "flow_head" not in k}, partial)
    not_a_dict = tmp_path / "list.pth"
    torch.save([torch.zeros(3)], not_a_dict)
    expected = "expected RAFT weights as a PyTorch state dict"
    for path, why in [
        (truncated, "cannot be read as a PyTorch file (truncated or not one"),
        (foreign, "is not RAFT weights in a known naming (keys conv1.weight, fc.bias"),
        (partial, "is not a RAFT small state dict in the authors' naming: 4 missing (e.g. update_block.flow_head"),
        (not_a_dict, "holds a list, not a state dict of tensors"),
        (tmp_path / "nowhere.pth", "flow weights file does not exist"),
    ]:
        with pytest.raises(InputError) as caught:
            _raft(path).make_backend()
        assert caught.value.one_line().startswith(f"{path}: {why}") and expected in _one_line(caught.value)


def test_settings_that_cannot_be_are_config_errors(small_weights):
    for make in (
        lambda: FlowConfig(backend="raft").make_backend(),  # no weights
        lambda: _raft(small_weights, preset="large").make_backend(),
        lambda: _raft(small_weights, params={"precision": "fp16"}).make_backend(),  # on a CPU
        lambda: _raft(small_weights, params={"iterations": 0}).make_backend(),
        lambda: FlowConfig(weights=str(small_weights)).make_backend(),  # DIS takes none
    ):
        with pytest.raises(ConfigError):
            make()


def _run(out: Path, config: FlowConfig, **options):
    return flow_cache_from(lambda: SlidingTexture(size=(96, 64)), out, config, source_name="texture", workers=1,
                           **options)  # fmt: skip


@pytest.mark.slow
def test_the_cache_names_the_weights_and_refuses_to_mix_them(small_weights, tmp_path):
    moved = tmp_path / "a" / "raft-small.pth"
    moved.parent.mkdir()
    shutil.copy(small_weights, moved)
    other = tmp_path / "raft_small_torchvision.pth"
    torch.save(to_torchvision_naming(load_weights(small_weights).state), other)
    config = _raft(moved, params={"iterations": 2})
    out = tmp_path / "flow.h5"
    _run(out, config)
    with FlowCacheReader(out) as cache:
        assert cache.config["backend"] == "raft" and cache.config["weights_file"] == str(moved.resolve())
        assert cache.config["params"] == {"preset": "small", "iterations": 2, "precision": "fp32",
                                          "weights_sha256": SHA256}  # fmt: skip
        # The cache's configuration computes its fields again (float16 in the cache).
        again = FlowConfig.of_cache(cache.config, device="cpu").make_function()
        texture = SlidingTexture(size=(96, 64))
        drive, frame = cache.frames()[0]
        np.testing.assert_allclose(
            again(texture.image(drive, frame - 1), texture.image(drive, frame)), cache.flow(drive, frame), atol=2e-2
        )
    # The same weights elsewhere are the same cache; other weights are refused, finished or in parts.
    assert _run(out, _raft(small_weights, params={"iterations": 2})).computed == 0
    with pytest.raises(StaleArtifactError, match=f"weights_sha256 {SHA256} -> [0-9a-f]{{64}}"):
        _run(out, _raft(other, params={"iterations": 2}))
    parts_out = tmp_path / "sharded.h5"
    _run(parts_out, config, shard=Shard(1, 2))
    with pytest.raises(StaleArtifactError, match="holds partial work with other settings"):
        _run(parts_out, _raft(other, params={"iterations": 2}))


@pytest.mark.slow
def test_a_cache_whose_weights_are_gone_names_the_file_and_digest(small_weights, tmp_path):
    moved = tmp_path / "raft-small.pth"
    shutil.copy(small_weights, moved)
    out = tmp_path / "flow.h5"
    _run(out, _raft(moved, params={"iterations": 1}))
    moved.unlink()
    with FlowCacheReader(out) as cache:
        settings = dict(cache.config)
    with pytest.raises(InputError) as caught:
        FlowConfig.of_cache(settings, device="cpu").make_backend()
    line = _one_line(caught.value)
    assert line.startswith(f"{moved.resolve()}: flow weights file does not exist") and SHA256 in line
    assert "--flow-weights FILE" in line
    assert (
        FlowConfig.of_cache(settings, weights=small_weights, device="cpu").make_backend().params == settings["params"]
    )
