"""Every camera frame, Velodyne scan and OXTS packet is checked at labelling time: a bad one is one line naming
the file (the drive is never labelled with it), and --skip-invalid skips its drive, saying which and why."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from bevmod_core.errors import BevmodError
from bevmod_core.labels import LabelsReader
from bevmod_label import label_kitti

DRIVE = "2011_09_26_drive_0001_sync"
OTHER = "2011_09_26_drive_0002_sync"


def frame(root: Path, number: int = 3, drive: str = OTHER) -> Path:
    return root / "2011_09_26" / drive / "image_02" / "data" / f"{number:010d}.png"


def scan(root: Path, number: int = 3, drive: str = OTHER) -> Path:
    return root / "2011_09_26" / drive / "velodyne_points" / "data" / f"{number:010d}.bin"


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])


def flip_bytes(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 4] = b"\x00\xff\x00\xff"
    path.write_bytes(bytes(data))


def other_size(path: Path) -> None:
    path.write_bytes(cv2.imencode(".png", np.zeros((50, 100, 3), np.uint8))[1].tobytes())


def a_folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def half_a_point(path: Path) -> None:
    path.write_bytes(path.read_bytes() + b"\x00" * 8)


def scan_beyond_the_frames(path: Path) -> None:
    shutil.copy(path, path.with_name(f"{40:010d}.bin"))


def oxts_packet_a_folder(root: Path) -> Path:
    path = root / "2011_09_26" / OTHER / "oxts" / "data" / "0000000005.txt"
    a_folder(path)
    return path


# name: (what to break, how, what the line says)
CASES: dict[str, tuple[Callable[[Path], Path], Callable[[Path], None], str]] = {
    "zero-byte PNG": (frame, lambda p: p.write_bytes(b""), "frame is an empty file (0 bytes), not a PNG"),
    "random bytes named .png": (frame, lambda p: p.write_bytes(os.urandom(3000)), "frame is not a PNG"),
    "a frame of another size": (frame, other_size, "frame is 100x50 but frame 0 of the drive is 310x94"),
    "a truncated PNG": (frame, truncate, "frame is a truncated PNG"),
    "a PNG with flipped bytes": (frame, flip_bytes, "frame is a damaged PNG (its IDAT chunk fails its CRC)"),
    "a folder named like a frame": (frame, a_folder, "cannot read frame"),
    "a scan of half a point more": (scan, half_a_point, "not whole points of 16 bytes"),
    "a scan beyond the OXTS frames": (scan, scan_beyond_the_frames, "holds scan 40 but oxts has 12 packets"),
    "a folder named like a scan": (scan, a_folder, "cannot read velodyne scan"),
    "an OXTS packet that cannot be read": (oxts_packet_a_folder, lambda p: None, "cannot read OXTS packet"),
}


@pytest.fixture
def root(synth_copy) -> Path:
    return synth_copy()


def broken(root: Path, case: str) -> Path:
    where, how, _ = CASES[case]
    path = where(root)
    how(path)
    return path if case != "a scan beyond the OXTS frames" else path.with_name(f"{40:010d}.bin")


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_file_stops_the_run_with_one_line_naming_it(root, tmp_path, case, workers):
    path = broken(root, case)
    with pytest.raises(BevmodError) as caught:
        label_kitti(root, tmp_path / "out.mcap", workers=workers)
    line = caught.value.one_line()
    assert "\n" not in line and CASES[case][2] in line, line
    assert str(path) in line
    assert "--skip-invalid" in line
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("case", ["zero-byte PNG", "a truncated PNG", "a scan of half a point more"])
def test_skip_invalid_skips_the_drive_naming_it_and_why(root, tmp_path, case):
    """Found before labelling (a header) or while labelling (a CRC): either way the drive is skipped, not half-used."""
    path = broken(root, case)
    summary = label_kitti(root, tmp_path / "out.mcap", workers=2, skip_invalid=True)
    assert [d.drive for d in summary.drives] == [DRIVE]
    assert len(summary.skipped) == 1
    assert summary.skipped[0].startswith(f"{OTHER}: ") and str(path) in summary.skipped[0]
    assert CASES[case][2] in summary.skipped[0]
    with LabelsReader(tmp_path / "out.mcap") as labels:
        assert labels.drives == [DRIVE] and labels.dataset["skipped"] == summary.skipped
    assert not (tmp_path / "out.mcap.parts").exists()


def test_depth_off_does_not_read_the_scans(root, tmp_path):
    from bevmod_label import LabelConfig

    half_a_point(scan(root))
    summary = label_kitti(root, tmp_path / "out.mcap", LabelConfig(depth=False))
    assert len(summary.drives) == 2


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
@pytest.mark.parametrize("where", [frame, scan], ids=["frame", "scan"])
def test_a_file_without_read_permission_is_one_line(root, tmp_path, where):
    path = where(root)
    path.chmod(0)
    with pytest.raises(BevmodError) as caught:
        label_kitti(root, tmp_path / "out.mcap")
    assert "cannot read" in caught.value.one_line() and str(path) in caught.value.one_line()
