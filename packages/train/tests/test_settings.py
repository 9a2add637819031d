"""Configuration layers: every preset and variant round-trips through its TOML file, overrides reach every field."""

from __future__ import annotations

import pytest

from bevmod_core.errors import ConfigError, InputError
from bevmod_train import PRESETS, VARIANTS, configure, parse_sets, preset, read_config_file, write_config_file
from bevmod_train.settings import to_toml


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_the_resolved_file_gives_back_the_same_configuration(name, variant, tmp_path):
    config = preset(name, variant, epochs=3, seed=7, val_drives=("a", "b*"))
    if config.model.head == "bev":
        config = config.with_changes(class_weights={"Van": 3.0})
    write_config_file(config, tmp_path / "config.toml")
    assert configure(read_config_file(tmp_path / "config.toml")) == config
    # whatever the presets become: the file holds every field, so a layer under it changes nothing
    assert configure({"preset": "paper"}, read_config_file(tmp_path / "config.toml")) == config


def test_layers_start_from_the_preset_they_name_and_later_ones_win():
    config = configure({"preset": "tiny", "lr": 1.0}, parse_sets(["variant=lift", "lr=2e-3", "model.grid.cell=1.0"]))
    lift = preset("tiny", "lift")
    assert (config.variant, config.lr, config.model.grid.cell) == ("lift", 2e-3, 1.0)
    assert config.with_changes(lr=lift.lr, model=lift.model) == lift  # the rest is the preset's for lift
    assert configure() == preset("paper")  # no layer: the paper's settings, the recommended variant


def test_set_values_are_toml_and_bare_words_are_strings():
    assert parse_sets(["lr=2e-3", "flip_average=off", "model.input_size=[320, 96]", "model.grid.cell=0.5"]) == {
        "lr": 2e-3,
        "flip_average": "off",
        "model": {"input_size": [320, 96], "grid": {"cell": 0.5}},
    }


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["lr"], "--set 'lr' is not FIELD=VALUE"),
        (["=3"], "--set '=3' is not FIELD=VALUE"),
        (["lr=1", "lr.x=2"], "lr is a value, not a section"),
    ],
)
def test_malformed_overrides_are_refused(items, message):
    with pytest.raises(ConfigError, match=message):
        parse_sets(items)


def test_unknown_fields_and_values_are_refused_by_name():
    with pytest.raises(ConfigError, match=r"unknown training configuration keys \['learning_rate'\]"):
        configure({"learning_rate": 1})
    with pytest.raises(ConfigError, match=r"unknown model configuration keys \['width'\]"):
        configure({"model": {"width": 1}})
    with pytest.raises(ConfigError, match="optimizer 'sgd' is not one of ranger, adamw"):
        configure({"optimizer": "sgd"})


def test_a_missing_or_malformed_file_is_one_line(tmp_path):
    with pytest.raises(InputError, match="configuration file does not exist"):
        read_config_file(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("epochs = = 3\n")
    with pytest.raises(InputError, match="not a TOML configuration file"):
        read_config_file(tmp_path / "bad.toml")


def test_toml_writes_what_tomllib_reads_back():
    import tomllib

    table = {"a": 1, "b": 2.5, "c": 'x"y', "d": [1, 2], "e": True, "f": None, "g": {"h": {"i": float("inf")}}, "j": {}}
    assert tomllib.loads(to_toml(table)) == {k: v for k, v in table.items() if v is not None}
