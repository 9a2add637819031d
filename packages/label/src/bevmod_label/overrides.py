"""Overrides: the reproducible replacement for the paper's manual refinement of motion labels.

A YAML or JSON file (README, "Overrides") with a list ``overrides`` of entries::

    - drive: 2011_09_26_drive_0001_sync
      track_id: 4
      frames: [10, 25]      # optional, inclusive drive frame indices; default the whole track
      state: static         # moving | static
      note: parked, box glitch at frame 5   # optional

Entries apply in file order (a later one wins where two overlap); the file's
entries and content hash are stored in the output.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from bevmod_core.errors import ConfigError, InputError
from bevmod_core.kitti import Tracklet

_KEYS = {"drive", "track_id", "frames", "state", "note"}


@dataclass(frozen=True)
class Override:
    drive: str
    track_id: int
    moving: bool
    first_frame: int | None = None  # inclusive drive frame range; None = the whole track
    last_frame: int | None = None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def read_overrides(path: Path) -> list[Override]:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError("overrides file does not exist", path) from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(
            f"overrides file is not valid {'JSON' if path.suffix.lower() == '.json' else 'YAML'}: {exc}".replace(
                "\n", " "
            ),
            path,
        ) from None
    entries = data.get("overrides") if isinstance(data, dict) else data
    if not isinstance(entries, list):
        raise ConfigError(
            "overrides file must hold a list 'overrides' of entries", path, hint="see packages/label/README.md"
        )
    return [_parse(i, entry, path) for i, entry in enumerate(entries)]


def _parse(index: int, entry: Any, path: Path) -> Override:
    where = f"override {index + 1}"
    if not isinstance(entry, dict):
        raise ConfigError(f"{where} is not a mapping", path)
    unknown = sorted(set(entry) - _KEYS)
    missing = sorted({"drive", "track_id", "state"} - set(entry))
    if unknown or missing:
        problem = f"unknown keys {unknown}" if unknown else f"missing {missing}"
        raise ConfigError(f"{where}: {problem} (keys: drive, track_id, frames, state, note)", path)
    if entry["state"] not in ("moving", "static"):
        raise ConfigError(f"{where}: state must be 'moving' or 'static', got {entry['state']!r}", path)
    track_id = entry["track_id"]
    if not isinstance(track_id, int) or isinstance(track_id, bool) or track_id < 0:
        raise ConfigError(f"{where}: track_id must be an integer >= 0, got {track_id!r}", path)
    first = last = None
    if "frames" in entry:
        frames = entry["frames"]
        if not (isinstance(frames, list) and len(frames) == 2 and all(isinstance(f, int) and f >= 0 for f in frames)):
            raise ConfigError(f"{where}: frames must be [first, last], two integers >= 0; got {frames!r}", path)
        first, last = frames
        if first > last:
            raise ConfigError(f"{where}: frames [{first}, {last}] run backwards", path)
    return Override(str(entry["drive"]), track_id, entry["state"] == "moving", first, last, str(entry.get("note", "")))


def override_mask(override: Override, tracklet: Tracklet) -> Any:
    """Bool (n,) over the track's frames that ``override`` sets."""
    frames = tracklet.frames
    first = tracklet.first_frame if override.first_frame is None else override.first_frame
    last = tracklet.last_frame if override.last_frame is None else override.last_frame
    return (frames >= first) & (frames <= last)


def check_against(overrides: list[Override], drive: str, tracklets: list[Tracklet], path: Path | None) -> None:
    """Refuse an override of ``drive`` that names a track it does not have or frames outside the track."""
    for o in overrides:
        if o.drive != drive:
            continue
        if o.track_id >= len(tracklets):
            raise ConfigError(
                f"override for {drive} names track {o.track_id}, but the drive has {len(tracklets)} tracks", path
            )
        t = tracklets[o.track_id]
        if o.first_frame is not None and (o.last_frame < t.first_frame or o.first_frame > t.last_frame):  # type: ignore[operator]
            raise ConfigError(
                f"override for {drive} track {o.track_id}: frames [{o.first_frame}, {o.last_frame}] "
                f"miss the track's frames {t.first_frame}..{t.last_frame}",
                path,
            )
