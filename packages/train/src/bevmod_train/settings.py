"""One way to configure a run: a TOML file, ``section.field=value`` overrides, and the resolved file a run keeps.

A run's configuration is resolved from layers, later ones winning: the preset
(``preset`` and ``variant`` name it), a config file, ``--set`` overrides, and
the command's own options. Every field of `TrainConfig` and of its
``[model]`` table (and ``[model.grid]``) can be given this way::

    preset = "tiny"
    variant = "lift"
    epochs = 6
    [model]
    encoder_width = 32

    bevmod train labels.mcap flow.h5 --out run/ --config run.toml --set lr=2e-3 --set model.grid.cell=0.25

The run folder keeps the resolved configuration as ``config.toml``, every
field written out, so ``--config run/config.toml`` repeats the run exactly
whatever the presets become.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import tomllib

from bevmod_core.errors import ConfigError, InputError
from bevmod_train.config import RECOMMENDED, TrainConfig, preset

CONFIG_FILE = "config.toml"  # the resolved configuration in a run folder


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The layer a TOML file gives; a missing or malformed file is one line naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError("configuration file does not exist", path)
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not a TOML configuration file ({exc})", path) from None


def parse_sets(items: Iterable[str]) -> dict[str, Any]:
    """The layer ``["lr=2e-3", "model.grid.cell=0.25", "variant=lift"]`` gives, as nested tables.

    A value is read as TOML (``2e-3``, ``true``, ``[320, 96]``, ``"text"``); one that is no TOML value is a string,
    so that ``variant=lift`` needs no quotes.
    """
    layer: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        path = key.strip().split(".")
        if not sep or not all(path):
            raise ConfigError(
                f"--set {item!r} is not FIELD=VALUE", hint="e.g. --set lr=2e-3 --set model.grid.cell=0.25"
            )
        try:
            value = tomllib.loads(f"value = {text.strip()}")["value"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        table = layer
        for name in path[:-1]:
            table = table.setdefault(name, {})
            if not isinstance(table, dict):
                raise ConfigError(f"--set {item!r}: {name} is a value, not a section")
        table[path[-1]] = value
    return layer


def merged(*layers: Mapping[str, Any]) -> dict[str, Any]:
    """The layers merged table by table, later ones winning; a field's value replaces, a table merges."""
    result: dict[str, Any] = {}
    for layer in layers:
        for key, value in layer.items():
            if isinstance(value, Mapping) and isinstance(result.get(key), dict):
                result[key] = merged(result[key], value)
            else:
                result[key] = dict(value) if isinstance(value, Mapping) else value
    return result


def configure(*layers: Mapping[str, Any]) -> TrainConfig:
    """The configuration these layers resolve to, on the preset and variant they name (default: paper, recommended)."""
    given = merged(*layers)
    base = preset(given.get("preset", "paper"), given.get("variant", RECOMMENDED))
    return TrainConfig.from_dict(merged(base.to_dict(), given))


def write_config_file(config: TrainConfig, path: str | Path) -> None:
    """``config`` as TOML, every field written out (a field that is None is left out: None is its default)."""
    Path(path).write_text(
        "# The resolved configuration of this run: `bevmod train --config` with this file repeats it.\n"
        + to_toml(config.to_dict())
    )


def to_toml(table: Mapping[str, Any], prefix: str = "") -> str:
    """A table of scalars, lists and sub-tables as TOML; what `tomllib` reads back to the same values."""
    lines = [
        f"{key} = {_value(value)}"
        for key, value in table.items()
        if value is not None and not isinstance(value, Mapping)
    ]
    text = "\n".join(lines) + ("\n" if lines else "")
    for key, value in table.items():
        if isinstance(value, Mapping):
            name = f"{prefix}{key}"
            text += f"\n[{name}]\n" + to_toml(value, f"{name}.")
    return text


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")
