"""Checkpoints: the weights, the configuration that shapes them and the versions that wrote them, in one file.

A checkpoint is a ``torch.save`` of a plain dict (loadable with
``torch.load(..., weights_only=True)``, so loading runs no pickled code)::

    format         "bevmod.model-checkpoint/1"
    bevmod_version the bevmod-model version that wrote it
    versions       bevmod packages, torch, numpy, ... (bevmod_core.provenance.versions)
    model_config   ModelConfig.to_dict()
    state_dict     the network's state dict
    extra          the caller's: epoch, metrics, provenance, optimizer state (tensors, numbers, strings, lists, dicts)
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import torch

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, InputError, StaleArtifactError
from bevmod_core.provenance import versions
from bevmod_model import __version__
from bevmod_model.model import BEVModNet, ModelConfig, build_model

FORMAT = "bevmod.model-checkpoint/1"


@dataclass(frozen=True)
class Checkpoint:
    model: BEVModNet  # built from `config`, weights loaded, in training mode as torch builds modules
    config: ModelConfig
    extra: dict[str, Any]
    bevmod_version: str


def save_checkpoint(
    path: str | Path, model: BEVModNet, config: ModelConfig, extra: dict[str, Any] | None = None
) -> Path:
    """Write ``model``'s weights with ``config`` and ``extra`` to ``path`` atomically (a temporary file, renamed)."""
    if model.config != config:
        raise ValueError(
            f"the model was built from another configuration: {', '.join(config_differences(model.config, config))}"
        )
    payload = {
        "format": FORMAT,
        "bevmod_version": __version__,
        "versions": versions(),
        "model_config": config.to_dict(),
        "state_dict": model.state_dict(),
        "extra": extra or {},
    }
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(
    path: str | Path, expect_config: ModelConfig | None = None, map_location: str = "cpu"
) -> Checkpoint:
    """Read a checkpoint and build its network; refuse it if ``expect_config`` is given and differs."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint does not exist", path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError) as exc:
        raise InputError(f"not a readable checkpoint ({type(exc).__name__})", path) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise InputError(f"not a bevmod model checkpoint (format {found!r}, expected {FORMAT!r})", path)
    written_by = payload.get("bevmod_version", "unknown")
    try:
        config = ModelConfig.from_dict(payload["model_config"])
    except ConfigError as exc:
        raise StaleArtifactError(
            f"its model configuration is not one this bevmod-model ({__version__}) reads: {exc.message}",
            path,
            hint=f"it was written by bevmod-model {written_by}",
        ) from None
    if expect_config is not None and config != expect_config:
        raise StaleArtifactError(
            f"checkpoint was made for another model configuration ({'; '.join(config_differences(config, expect_config))})",
            path,
            hint="load it without an expected configuration to use its own, or train one for this configuration",
        )
    model = build_model(config)
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise StaleArtifactError(
            f"its weights do not fit the network its configuration builds ({first[:160]})",
            path,
            hint=f"written by bevmod-model {written_by}, this is {__version__}",
        ) from None
    return Checkpoint(model=model, config=config, extra=payload.get("extra", {}), bevmod_version=written_by)


def config_differences(found: ModelConfig, expected: ModelConfig) -> list[str]:
    """``name: found != expected`` for each field where the two differ."""
    return [
        f"{f.name}: {getattr(found, f.name)!r} != {getattr(expected, f.name)!r}"
        for f in fields(ModelConfig)
        if getattr(found, f.name) != getattr(expected, f.name)
    ]
