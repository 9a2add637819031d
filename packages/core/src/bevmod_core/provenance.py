"""Provenance: what made an artifact, so a later stage can refuse a mismatched input.

Every artifact stores a `provenance` block (versions, the code that made it,
the config, the identities of its inputs) and an ``artifact_id``: a hash of
exactly the parts that decide its content (stage, config, inputs), not of
when, where or by which commit it ran. A consumer records the ``artifact_id``
of what it read. ``code`` names the bevmod version and, where bevmod runs from
a git checkout (an editable install), the commit and whether the work tree
had uncommitted changes.
"""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import json
import platform
import subprocess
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
    "bevmod-pipeline",
    "bevmod",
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


@functools.cache
def code_version() -> dict[str, Any]:
    """bevmod's version, and the git commit (with a dirty flag) where the code is a git checkout; else commit None."""
    try:
        bevmod_version = version("bevmod-core")
    except PackageNotFoundError:
        bevmod_version = "0.0.0+unknown"
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            result = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return result.stdout.strip() if result.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:  # an installed copy in site-packages, or no git
        return {"version": bevmod_version, "commit": None, "dirty": None}
    return {
        "version": bevmod_version,
        "commit": commit,
        "dirty": bool(git("status", "--porcelain", "--untracked-files=no")),
    }


def make_provenance(stage: str, config: dict[str, Any], inputs: dict[str, Any]) -> dict[str, Any]:
    """The provenance block of an artifact; ``artifact_id`` hashes stage, config and inputs only."""
    return {
        "stage": stage,
        "artifact_id": sha256_json({"stage": stage, "config": config, "inputs": inputs})[:32],
        "config": config,
        "inputs": inputs,
        "code": code_version(),
        "versions": versions(),
        "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "host": {"platform": platform.platform(), "machine": platform.machine()},
    }
