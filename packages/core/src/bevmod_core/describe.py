"""`describe(path)`: what a KITTI raw root, a drive, or a bevmod artifact holds, as plain data.

Artifacts are recognised by suffix: ``.mcap`` (labels, predictions), ``.h5``
(flow cache), ``.pt`` (checkpoints, read with ``weights_only=True``); a folder
holding ``run.json`` is a training run.
bevmod's own metadata is JSON: an MCAP metadata record's ``json`` value, an
HDF5 attribute ``provenance``.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from bevmod_core.errors import InputError
from bevmod_core.kitti.drive import DRIVE_DIR, KittiDrive, find_drives


def describe(path: Path) -> dict[str, Any]:
    """What ``path`` holds, as plain data whose text can always be printed."""
    return _printable(_describe(path))


def _printable(value: Any) -> Any:
    """``value`` with text that does not encode (names garbled on disk decode to lone surrogates) escaped."""
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    if isinstance(value, dict):
        return {_printable(k): _printable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_printable(v) for v in value]
    return value


def _describe(path: Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise InputError("does not exist", path)
    if path.is_dir():
        if (path / "run.json").is_file():
            return describe_run(path)
        if DRIVE_DIR.match(path.name):
            return {"kitti_drive": str(path), **describe_drive(KittiDrive.from_path(path))}
        drives = find_drives(path)
        return {"kitti_root": str(path), "drives": {d.name: describe_drive(d) for d in drives}}
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return describe_mcap(path)
    if suffix in (".h5", ".hdf5"):
        return describe_hdf5(path)
    if suffix in (".pt", ".pth", ".ckpt"):
        return describe_checkpoint(path)
    raise InputError("unknown kind of file (expected a KITTI folder, .mcap, .h5 or .pt)", path)


def describe_drive(drive: KittiDrive) -> dict[str, Any]:
    sensors = drive.sensors()
    info: dict[str, Any] = {"frames": drive.num_frames, "sensors": sensors}
    images = drive.image_frames(2)
    info["image_02_frames"] = len(images)
    size = drive.image_size(2)
    if size:
        info["image_02_size"] = f"{size[0]}x{size[1]}"
    velodyne = drive.path / "velodyne_points" / "data"
    info["velodyne_scans"] = len(list(velodyne.glob("*.bin"))) if velodyne.is_dir() else 0
    if drive.tracklet_path.is_file():
        counts = Counter(t.object_type for t in drive.tracklets)
        info["tracklets"] = dict(sorted(counts.items()))
    else:
        info["tracklets"] = "none (no tracklet_labels.xml)"
    calib = drive.calibration
    info["calibration_image_size"] = "{}x{}".format(*calib.image_size(2))
    return info


def _json_or_text(text: str) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return text


def describe_mcap(path: Path) -> dict[str, Any]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: {k: _json_or_text(v) for k, v in m.metadata.items()} for m in reader.iter_metadata()}
    except (McapError, ValueError, EOFError) as exc:
        raise InputError(f"not a readable MCAP file ({exc})", path) from None
    if summary is None:
        raise InputError("MCAP file has no summary section (was it written completely?)", path)
    stats = summary.statistics
    counts = stats.channel_message_counts if stats else {}
    # A topic may have one channel per drive: count its messages over all of them.
    channels: dict[str, dict[str, Any]] = {}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else ""
        entry = channels.setdefault(ch.topic, {"schema": schema, "encoding": ch.message_encoding, "messages": 0,
                                               "channels": 0})  # fmt: skip
        entry["messages"] += counts.get(ch.id, 0)
        entry["channels"] += 1
    info: dict[str, Any] = {"mcap": str(path), "channels": channels}
    if stats:
        info["messages"] = stats.message_count
        info["duration_s"] = round((stats.message_end_time - stats.message_start_time) / 1e9, 3)
    info["metadata"] = {name: values.get("json", values) for name, values in metadata.items()}
    return info


def describe_hdf5(path: Path) -> dict[str, Any]:
    import h5py

    def attributes(obj: Any) -> dict[str, Any]:
        return {k: _json_or_text(v if isinstance(v, str) else str(v)) for k, v in obj.attrs.items()}

    def group(name: str, g: Any) -> dict[str, Any]:
        if g is None:  # h5py gives None for a link whose object header it cannot read
            raise ValueError(f"the object {name!r} cannot be opened")
        return {"datasets": len(g.keys()) if isinstance(g, h5py.Group) else 1, **attributes(g)}

    try:
        with h5py.File(path, "r") as f:
            attrs = attributes(f)
            groups = {name: group(name, g) for name, g in f.items()}
    # Damaged metadata surfaces from HDF5 as any of these (a garbled group header as RuntimeError, a
    # garbled attribute as OSError or a decoding error): all mean the file cannot be described.
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        text = " ".join(str(exc).split())  # HDF5's messages can span lines
        raise InputError(f"not a readable HDF5 file ({type(exc).__name__}: {text})", path) from None
    return {"hdf5": str(path), "attributes": attrs, "groups": groups}


def describe_checkpoint(path: Path) -> dict[str, Any]:
    try:
        import torch
    except ImportError:
        raise InputError("reading a checkpoint needs torch (pip install packages/model)", path) from None
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=True)  # read what is asked
    except Exception as exc:  # torch raises many kinds for a bad file; all mean "not a checkpoint"
        raise InputError(f"not a readable checkpoint ({type(exc).__name__})", path) from None
    if not isinstance(checkpoint, dict):
        raise InputError("not a bevmod checkpoint (not a dict)", path)
    info: dict[str, Any] = {"checkpoint": str(path)}
    for key, value in checkpoint.items():
        tensors = _tensors(value)
        if tensors:  # weights, optimiser moments, random states: their size, not their values
            info[key] = f"{len(tensors)} tensors, {sum(t.numel() for t in tensors):,} values"
        elif not hasattr(value, "shape"):
            info[key] = value
    return info


def _tensors(value: Any) -> list[Any]:
    """The tensors anywhere inside ``value`` (nested dicts and lists)."""
    if hasattr(value, "shape") and hasattr(value, "numel"):
        return [value]
    if isinstance(value, dict):
        return [t for v in value.values() for t in _tensors(v)]
    if isinstance(value, (list, tuple)):
        return [t for v in value for t in _tensors(v)]
    return []


RUN_FILES = (
    "run.json",
    "config.toml",
    "log.txt",
    "last.pt",
    "best.pt",
    "state.pt",
    "metrics.jsonl",
    "metrics.csv",
    "curves.png",
)


def describe_run(path: Path) -> dict[str, Any]:
    """A `bevmod train` run folder: what it trains, how far it got, and what a rerun or --resume makes of it."""
    metrics, state = path / "metrics.jsonl", path / "state.pt"
    try:
        run = json.loads((path / "run.json").read_text())
        config, inputs = dict(run["config"]), dict(run.get("inputs") or {})
        rows = [json.loads(line) for line in metrics.read_text().splitlines()] if metrics.is_file() else []
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(
            f"not a readable training run: run.json or metrics.jsonl ({type(exc).__name__})", path
        ) from None
    epochs = config.get("epochs")
    if not state.is_file():
        done, status = 0, "stopped before its first epoch was saved: the same command, or --resume, starts it again"
    else:  # state.pt is what --resume continues from (metrics.jsonl is written just after it)
        done = int(describe_checkpoint(state).get("epochs_done") or 0)
        status = "finished" if done == epochs else f"stopped after epoch {done} of {epochs}: --resume continues it"
    info: dict[str, Any] = {
        "training_run": str(path),
        "format": run.get("format"),
        "preset": config.get("preset"),
        "variant": config.get("variant"),
        "epochs": epochs,
        "epochs_done": done,
        "status": status,
        "samples": run.get("samples"),
        "split": run.get("split"),
        "inputs": {name: ref.get("path") if isinstance(ref, dict) else ref for name, ref in inputs.items()},
        "files": [name for name in RUN_FILES if (path / name).is_file()],
    }
    if rows:
        last = rows[-1]
        info["last_epoch"] = {k: last[k] for k in ("train_loss", "val_loss", "val_moving_iou") if k in last}
    return info
