"""Fixtures: writable copies of the real KITTI sample, and one labelled MCAP of it per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from bevmod_label import label_kitti

DRIVE = "2011_09_26_drive_0001_sync"


def copy_sample(kitti_sample: Path, target: Path, drive_numbers: tuple[str, ...] = ("0001",)) -> Path:
    """A KITTI root under ``target`` holding the real drive as each of ``drive_numbers``."""
    date = target / "2011_09_26"
    date.mkdir(parents=True)
    for calib in (kitti_sample / "2011_09_26").glob("calib_*.txt"):
        shutil.copy(calib, date / calib.name)
    for number in drive_numbers:
        shutil.copytree(kitti_sample / "2011_09_26" / DRIVE, date / f"2011_09_26_drive_{number}_sync")
    return target


@pytest.fixture
def sample_copy(kitti_sample: Path, tmp_path: Path) -> Path:
    """A writable KITTI root holding the real drive."""
    return copy_sample(kitti_sample, tmp_path / "kitti")


@pytest.fixture
def two_drives(kitti_sample: Path, tmp_path: Path) -> Path:
    """A writable KITTI root holding the real drive twice, as drives 0001 and 0002."""
    return copy_sample(kitti_sample, tmp_path / "kitti", ("0001", "0002"))


@pytest.fixture(scope="session")
def labelled_sample(kitti_sample: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real sample labelled with the default configuration."""
    out = tmp_path_factory.mktemp("labels") / "sample.mcap"
    label_kitti(kitti_sample, out)
    return out


SYNTH_SIZE = (310, 94)


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two synthetic drives of 12 frames with Velodyne scans and exact tracklets (annotation noise 0); read only."""
    from bevmod_synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("synth") / "kitti"
    generate(root, SynthConfig(drives=2, frames=12, seed=5, image_size=SYNTH_SIZE, annotation_noise=0))
    return root


@pytest.fixture
def synth_copy(synth_root: Path, tmp_path: Path):
    """``synth_copy(copies=0)``: a writable copy of `synth_root`, plus ``copies`` more drives copied from its first
    (numbered 0101, 0102, ...), under ``tmp_path / "kitti"``."""

    def make(copies: int = 0) -> Path:
        target = tmp_path / "kitti"
        shutil.copytree(synth_root, target)
        date = next(p for p in target.iterdir() if p.is_dir())
        first = sorted(p for p in date.iterdir() if p.is_dir())[0]
        for k in range(copies):
            shutil.copytree(first, date / f"{date.name}_drive_{101 + k:04d}_sync")
        return target

    return make
