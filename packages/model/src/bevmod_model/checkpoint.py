"""Checkpoints: the weights, the configuration that shapes them and the versions that wrote them, in one file.

A checkpoint is a ``torch.save`` of a plain dict (loadable with
``torch.load(..., weights_only=True)``, so loading runs no pickled code)::

    format         "bevmod.model-checkpoint/2"
    bevmod_version the bevmod-model version that wrote it
    code           the bevmod version and git commit (bevmod_core.provenance.code_version)
    versions       bevmod packages, torch, numpy, ... (bevmod_core.provenance.versions)
    model_config   ModelConfig.to_dict()
    state_dict     the network's state dict
    record         TrainingRecord.to_dict(): how it was trained (bevmod_model.record)

The file is torch's zip archive, which records a CRC-32 of every member;
torch does not check them when it loads, so `load_checkpoint` does
(`bevmod_core.verify.check_zip`) before it unpickles anything: a damaged
checkpoint is one line, never weights read from changed bytes.

Format 1 (bevmod 0.1) kept a free-form ``extra`` dict instead of the record;
`load_checkpoint` converts it (`record_from_v1`), filling the flow settings
from the flow cache it names where that file is still there.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import torch

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.provenance import code_version, versions
from bevmod_core.verify import check_zip
from bevmod_model import __version__
from bevmod_model.config import ModelConfig
from bevmod_model.model import BEVModNet, build_model
from bevmod_model.record import ArtifactRef, TrainingRecord

FORMAT = "bevmod.model-checkpoint/2"
FORMAT_V1 = "bevmod.model-checkpoint/1"
REMAKE = "the file is damaged: use another copy, or train again with `bevmod train`"


@dataclass(frozen=True)
class Checkpoint:
    model: BEVModNet  # built from `config`, weights loaded, in training mode as torch builds modules
    config: ModelConfig
    record: TrainingRecord
    bevmod_version: str
    converted_from: str | None = None  # the older format it was read from, if any


def save_checkpoint(
    path: str | Path, model: BEVModNet, config: ModelConfig, record: TrainingRecord | None = None
) -> Path:
    """Write ``model``'s weights with ``config`` and ``record`` to ``path`` atomically (a temporary file, renamed)."""
    if model.config != config:
        raise ValueError(
            f"the model was built from another configuration: {', '.join(config_differences(model.config, config))}"
        )
    payload = {
        "format": FORMAT,
        "bevmod_version": __version__,
        "code": code_version(),
        "versions": versions(),
        "model_config": config.to_dict(),
        "state_dict": model.state_dict(),
        "record": (record or TrainingRecord()).to_dict(),
    }
    return save_payload(path, payload)


def save_payload(path: str | Path, payload: dict[str, Any]) -> Path:
    """``torch.save`` of ``payload`` to ``path`` atomically; a full disk or a read-only place is one line.

    torch.save through a file object, not a path: given a path, torch's own C++
    writer reports a full disk as an errno-less RuntimeError, where Python's
    file reports ENOSPC, which `atomic_path` turns into one line naming the
    file and the space it needs.
    """
    path = Path(path)
    with atomic_path(path, needed_bytes=tensor_bytes(payload)) as tmp, open(tmp, "wb") as f:
        torch.save(payload, f)
    return path


def tensor_bytes(value: Any) -> int:
    """The bytes of the tensors in ``value`` (nested dicts, lists, tuples): about what torch.save writes."""
    if isinstance(value, torch.Tensor):
        return value.untyped_storage().nbytes()
    if isinstance(value, dict):
        return sum(tensor_bytes(v) for v in value.values())
    if isinstance(value, list | tuple):
        return sum(tensor_bytes(v) for v in value)
    return 0


def load_checkpoint(
    path: str | Path, expect_config: ModelConfig | None = None, map_location: str = "cpu"
) -> Checkpoint:
    """Read a checkpoint and build its network; refuse it if ``expect_config`` is given and differs."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint does not exist", path)
    check_zip(path, REMAKE)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError) as exc:
        raise InputError(f"not a readable checkpoint ({type(exc).__name__})", path) from None
    if not isinstance(payload, dict) or payload.get("format") not in (FORMAT, FORMAT_V1):
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise InputError(f"not a bevmod model checkpoint (format {found!r}, expected {FORMAT!r})", path)
    written_by = payload.get("bevmod_version", "unknown")
    try:
        if payload["format"] == FORMAT_V1:
            record = record_from_v1(payload.get("extra", {}))
        else:
            record = TrainingRecord.from_dict(payload["record"])
    except (ConfigError, KeyError, TypeError) as exc:
        why = exc.message if isinstance(exc, ConfigError) else f"{type(exc).__name__}: {exc}"
        raise StaleArtifactError(
            f"its training record is not one this bevmod-model ({__version__}) reads: {why}",
            path,
            hint=f"it was written by bevmod-model {written_by}",
        ) from None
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
    converted = FORMAT_V1 if payload["format"] == FORMAT_V1 else None
    return Checkpoint(model=model, config=config, record=record, bevmod_version=written_by, converted_from=converted)


def record_from_v1(extra: dict[str, Any]) -> TrainingRecord:
    """The training record of a format-1 checkpoint, from its ``extra`` dict (bevmod 0.1's train package wrote it).

    Format 1 named the flow cache but not its settings: they are read from the
    cache where it is still there with the same identity, else left unknown.
    """
    train = extra.get("train_config", {})
    inputs = extra.get("inputs", {})
    split = extra.get("split", {})
    labels, flow = inputs.get("labels"), inputs.get("flow")
    flow_settings = None
    if flow and Path(flow["path"]).is_file():
        try:
            with FlowCacheReader(Path(flow["path"])) as cache:
                if cache.artifact_id == flow["artifact_id"]:
                    flow_settings = dict(cache.config)
        except InputError:
            flow_settings = None
    classes = train.get("classes")
    return TrainingRecord(
        variant=train.get("variant", "unknown"),
        preset=train.get("preset", "none"),
        classes=tuple(VEHICLE_CLASSES) if classes == "vehicles" else None,
        labels=ArtifactRef(labels["path"], labels["artifact_id"]) if labels else None,
        flow=ArtifactRef(flow["path"], flow["artifact_id"]) if flow else None,
        flow_settings=flow_settings,
        train_drives=tuple(split.get("train", ())),
        val_drives=tuple(split.get("val", ())),
        epoch=extra.get("epoch"),
        metrics=extra.get("metrics") or {},
        best=extra.get("best") or {},
        train_config=train,
        provenance=extra.get("provenance") or {},
    )


def config_differences(found: ModelConfig, expected: ModelConfig) -> list[str]:
    """``name: found != expected`` for each field where the two differ."""
    return [
        f"{f.name}: {getattr(found, f.name)!r} != {getattr(expected, f.name)!r}"
        for f in fields(ModelConfig)
        if getattr(found, f.name) != getattr(expected, f.name)
    ]
