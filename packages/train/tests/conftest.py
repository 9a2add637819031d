"""Fixtures: the real KITTI sample as three drives, labelled, with its flow cache (see `train_inputs`)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

# One intra-op thread: the tests' tensors are small, and on shared cores OpenMP's spinning threads
# make a two-thread step many times slower than a one-thread step.
torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).parent))  # `train_inputs`, importable by name also in torchrun's processes

from train_inputs import DRIVES, Inputs, labelled  # noqa: E402


@pytest.fixture(scope="session")
def three_drives(kitti_sample: Path, tmp_path_factory: pytest.TempPathFactory) -> Inputs:
    return labelled(kitti_sample, tmp_path_factory.mktemp("three_drives"), DRIVES)
