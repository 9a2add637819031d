"""Small synthetic drives, written once per test session."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import pytest

from bevmod_synth import SynthConfig, generate

# 2 drives x 12 frames at a quarter of KITTI's size, every sensor and the flow, tracklets without noise
EXACT = SynthConfig(drives=2, frames=12, seed=7, image_size=(310, 94), write_flow=True, annotation_noise=0.0)
NOISY = SynthConfig(drives=1, frames=12, seed=7, image_size=(160, 48), write_velodyne=False)


@pytest.fixture(scope="session")
def exact_config() -> SynthConfig:
    return EXACT


@pytest.fixture(scope="session")
def noisy_config() -> SynthConfig:
    return NOISY


@pytest.fixture(scope="session")
def exact_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_exact")
    generate(root, EXACT)
    return root


@pytest.fixture(scope="session")
def noisy_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_noisy")
    generate(root, NOISY)
    return root


@pytest.fixture(scope="session")
def digest() -> Callable[[Path], dict[str, str]]:
    """A tree as {relative path: sha256} of every file under it, to compare two runs file for file.

    The sidecar's ``provenance.code`` (the checkout's commit and dirty flag) is left out of its hash: in a
    shared checkout the commit can move between two runs of one test; everything else is compared as written.
    """

    def content(path: Path) -> bytes:
        if path.name != "ground_truth.json":
            return path.read_bytes()
        truth = json.loads(path.read_text())
        truth["provenance"].pop("code", None)
        return json.dumps(truth, indent=1).encode()

    def tree(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(content(p)).hexdigest()
            for p in sorted(Path(root).rglob("*"))
            if p.is_file()
        }

    return tree
