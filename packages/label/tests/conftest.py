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
