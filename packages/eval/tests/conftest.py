"""Fixtures: two synthetic drives labelled with their flow cache, and small checkpoints to evaluate on them.

Drives are `bevmod synth`'s (12 frames at 414x125), labelled on the labels'
default 0.25 m grid; the checkpoints are small networks on the ``tiny`` preset's grid
(0.5 m cells), so scoring moves the labels onto the model's grid. Random
initialisation is enough to check what the report holds; the one trained run
(one epoch) is there for what only a training run records (its split, its
inputs).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # `eval_inputs`, importable by name from the tests

from eval_inputs import Synthetic, random_checkpoint, small

from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_synth import SynthConfig, generate
from bevmod_train.config import preset
from bevmod_train.run import train


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Synthetic:
    folder = tmp_path_factory.mktemp("synthetic")
    data = Synthetic(folder / "kitti", folder / "labels.mcap", folder / "flow.h5")
    generate(data.kitti, SynthConfig(drives=2, frames=12, image_size=(414, 125), write_velodyne=False))
    label_kitti(data.kitti, data.labels, workers=1)
    flow_cache(data.labels, data.flow, FlowConfig(), workers=1)
    return data


@pytest.fixture(scope="session")
def random_checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Randomly initialised small networks saved by the model package: the variants of the paper's Table 2."""
    folder = tmp_path_factory.mktemp("checkpoints") / "random"
    return {
        v: random_checkpoint(folder / f"{v}.pt", small(preset("tiny", v).model)) for v in ("flow", "rgb_prev", "front")
    }


@pytest.fixture(scope="session")
def trained_run(synthetic: Synthetic, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-epoch training run of a small network, drive 0002 held out for validation."""
    config = preset("tiny", "flow", epochs=1, batch_size=4, workers=0, val_drives=("*_0002_sync",))
    run = tmp_path_factory.mktemp("runs") / "tiny-flow"
    train(synthetic.labels, synthetic.flow, run, config.with_changes(model=small(config.model)))
    return run / "best.pt"
