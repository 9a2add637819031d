"""Fixtures: two synthetic drives labelled with their flow cache, and small checkpoints to evaluate on them.

Drives are `bevmod synth`'s (12 frames at 414x125), labelled on the labels'
default 0.25 m grid; the checkpoints are small networks on the ``tiny`` preset's grid
(0.5 m cells), so scoring moves the labels onto the model's grid. Random
initialisation is enough to check what the report holds; the "trained" one
carries a training record as `bevmod train` writes it (inputs, split, a
threshold chosen on its validation drive).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # `eval_inputs`, importable by name from the tests

from eval_inputs import DRIVES, Synthetic, random_checkpoint, small

from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_model import ArtifactRef, TrainingRecord
from bevmod_synth import SynthConfig, generate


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
    return {v: random_checkpoint(folder / f"{v}.pt", small(v)) for v in ("flow", "rgb_prev", "front")}


@pytest.fixture(scope="session")
def trained_run(synthetic: Synthetic, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small network with the record of a run trained on drive 0001, drive 0002 held out, threshold 0.4."""
    with LabelsReader(synthetic.labels) as labels, FlowCacheReader(synthetic.flow) as flow:
        record = TrainingRecord(
            variant="flow",
            preset="tiny",
            classes=("Car", "Van", "Truck"),
            labels=ArtifactRef(str(labels.path), labels.artifact_id),
            flow=ArtifactRef(str(flow.path), flow.artifact_id),
            flow_settings=dict(flow.config),
            train_drives=(DRIVES[0],),
            val_drives=(DRIVES[1],),
            threshold=0.4,
            threshold_chosen_on="the validation drive",
            epoch=1,
        )
    path = tmp_path_factory.mktemp("runs") / "tiny-flow" / "best.pt"
    return random_checkpoint(path, small("flow"), seed=1, record=record)
