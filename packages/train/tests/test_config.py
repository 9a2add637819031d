"""Presets, variants, the configuration's checks and its round trip; the optimiser and schedule it builds."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_model import ModelConfig
from bevmod_train import RECOMMENDED, VARIANTS, Ranger, TrainConfig, preset
from bevmod_train.optim import build_optimizer, build_scheduler


def test_paper_preset_is_the_papers_setup():
    config = preset("paper", "flow")
    assert (config.batch_size, config.epochs, config.optimizer) == (16, 60, "ranger")
    assert config.model == ModelConfig()  # ResNet18 at width 64, 832x256, the labels' default grid
    assert config.model.encoder_width == 64 and config.model.grid == BEVGrid()


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_of_every_preset_round_trips_through_its_dict(variant):
    for name in ("paper", "tiny"):
        config = preset(name, variant, val_drives=("*_0004_sync",))
        assert TrainConfig.from_dict(config.to_dict()) == config
        assert config.model.motion == VARIANTS[variant]["motion"]


def test_the_recommended_variant_is_the_default_and_the_only_one_with_depth_supervision():
    config = preset("tiny")
    assert (config.variant, config.model.view_transform, config.model.motion) == (RECOMMENDED, "lift", "flow")
    assert config.depth_weight > 0 and preset("tiny", "lift").depth_weight == 0
    with pytest.raises(ConfigError, match="depth weight"):
        preset("tiny", "lift", depth_weight=1.0)
    with pytest.raises(ConfigError, match="depth weight"):
        preset("tiny", "depth", depth_weight=0.0)


def test_the_tiny_lifted_models_weight_the_moving_cells_up_less_and_the_papers_rows_keep_enets_weights():
    for variant in VARIANTS:
        lifted = variant in ("depth", "lift")
        assert preset("tiny", variant).enet_c == (1.10 if lifted else 1.02), variant
        assert preset("tiny", variant).dice_weight == (1.0 if lifted else 0.0), variant
        assert preset("paper", variant).enet_c == 1.02
    # a run.json or checkpoint written before the setting existed trained with ENet's 1.02
    old = {k: v for k, v in preset("tiny", "depth").to_dict().items() if k != "enet_c"}
    assert TrainConfig.from_dict(old).enet_c == 1.02
    for c in (1.0, 0.5):
        with pytest.raises(ConfigError, match="enet_c must be > 1"):
            preset("tiny", enet_c=c)


def test_refusals():
    with pytest.raises(ConfigError, match="preset 'huge'"):
        preset("huge")
    with pytest.raises(ConfigError, match="not variant 'rgb'"):
        TrainConfig(variant="rgb", model=ModelConfig(motion="flow"))
    with pytest.raises(ConfigError, match="symmetric"):
        preset("tiny").with_changes(model=dataclasses.replace(preset("tiny").model, grid=BEVGrid(x_min=-20.0)))
    preset("tiny", flip_probability=0.0).with_changes(
        model=dataclasses.replace(preset("tiny").model, grid=BEVGrid(x_min=-20.0))
    )
    with pytest.raises(ConfigError, match="not both"):
        preset("tiny", val_drives=("a",), split_file="split.json")
    with pytest.raises(ConfigError, match="unknown training configuration keys"):
        TrainConfig.from_dict({**preset("tiny").to_dict(), "momentum": 0.9})
    for weights, variant in (({"Lorry": 2.0}, "depth"), ({"Van": 0.0}, "depth"), ({"Van": 2.0}, "front")):
        with pytest.raises(ConfigError, match="class weights"):
            preset("tiny", variant, class_weights=weights)
    weighted = preset("tiny", class_weights={"Van": 2.0, "Truck": 2})
    assert weighted.class_weights == (("Van", 2.0), ("Truck", 2.0)) and hash(weighted) == hash(weighted)
    assert TrainConfig.from_dict(json.loads(json.dumps(weighted.to_dict()))) == weighted


def test_ranger_or_adamw_with_their_schedules():
    params = [torch.nn.Parameter(torch.zeros(3))]
    assert isinstance(build_optimizer(params, preset("tiny")), Ranger)
    adamw = preset("tiny", optimizer="adamw", schedule="cosine", warmup_epochs=1.0, weight_decay=0.01)
    optimizer = build_optimizer(params, adamw)
    assert isinstance(optimizer, torch.optim.AdamW) and optimizer.defaults["weight_decay"] == 0.01
    scheduler = build_scheduler(optimizer, adamw, steps_per_epoch=10)
    lrs = []
    for _ in range(adamw.epochs * 10):
        lrs.append(scheduler.get_last_lr()[0])
        optimizer.step()
        scheduler.step()
    assert lrs[0] == pytest.approx(adamw.lr / 10) and max(lrs) == pytest.approx(adamw.lr)
    assert lrs[-1] == pytest.approx(adamw.lr * adamw.min_lr_factor)
