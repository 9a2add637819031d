"""Provenance: what made an artifact, so a later stage can refuse a mismatched input.

Every artifact stores a `provenance` block (versions, the config that made
it, the identities of its inputs) and an ``artifact_id``: a hash of exactly
the parts that decide its content (stage, config, inputs), not of when or
where it ran. A consumer records the ``artifact_id`` of what it read.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import platform
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

_PACKAGES = (
    "bevmod-core",
    "bevmod-synth",
    "bevmod-label",
    "bevmod-flow",
    "bevmod-model",
    "bevmod-train",
    "bevmod-eval",
)


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def sha256_json(value: Any) -> str:
    """Hash of a JSON-able value, independent of key order."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def versions() -> dict[str, str]:
    """Versions of the installed bevmod packages and of the libraries that shape results."""
    found = {"python": platform.python_version()}
    for name in (*_PACKAGES, "numpy", "opencv-python-headless", "torch", "h5py", "mcap"):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            continue
    return found


def make_provenance(stage: str, config: dict[str, Any], inputs: dict[str, Any]) -> dict[str, Any]:
    """The provenance block of an artifact; ``artifact_id`` hashes stage, config and inputs only."""
    return {
        "stage": stage,
        "artifact_id": sha256_json({"stage": stage, "config": config, "inputs": inputs})[:32],
        "config": config,
        "inputs": inputs,
        "versions": versions(),
        "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "host": {"platform": platform.platform(), "machine": platform.machine()},
    }
