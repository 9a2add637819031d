"""Every malformed KITTI input gives a `KittiFormatError`/`InputError` naming the file: never a traceback
of another kind and never a silent wrong value. Each case starts from a copy of the real sample."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from bevmod_core.errors import InputError, KittiFormatError
from bevmod_core.kitti import find_drives

DATE = "2011_09_26"
DRIVE = f"{DATE}_drive_0001_sync"


@pytest.fixture
def root(kitti_sample, tmp_path) -> Path:
    """A writable copy of the sample (images of camera 2 only, to keep it small)."""
    dst = tmp_path / "kitti"
    src = kitti_sample / DATE
    (dst / DATE).mkdir(parents=True)
    for f in src.glob("calib_*.txt"):
        shutil.copy(f, dst / DATE / f.name)
    for part in ("oxts", "image_02", "velodyne_points"):
        shutil.copytree(src / DRIVE / part, dst / DATE / DRIVE / part)
    shutil.copy(src / DRIVE / "tracklet_labels.xml", dst / DATE / DRIVE / "tracklet_labels.xml")
    return dst


def _edit(path: Path, change: Callable[[str], str]) -> None:
    path.write_text(change(path.read_text()))


def _drop_line(key: str) -> Callable[[str], str]:
    return lambda text: "\n".join(line for line in text.splitlines() if not line.startswith(key + ":"))


CASES: dict[str, tuple[Callable[[Path], None], str, str]] = {
    # name: (break the copy, what to read, what the message must say)
    "missing calibration key": (
        lambda d: _edit(d / "calib_cam_to_cam.txt", _drop_line("P_rect_02")),
        "calibration",
        "'P_rect_02' is missing",
    ),
    "calibration key with too few values": (
        lambda d: _edit(d / "calib_velo_to_cam.txt", lambda t: t.replace("T: -4.069766e-03 ", "T: ")),
        "calibration",
        "'T' has 2 values, expected 3",
    ),
    "calibration file missing": (
        lambda d: (d / "calib_imu_to_velo.txt").unlink(),
        "calibration",
        "calibration file is missing",
    ),
    "empty calibration file": (
        lambda d: (d / "calib_cam_to_cam.txt").write_text(""),
        "calibration",
        "calibration file is empty",
    ),
    "calibration value not a number": (
        lambda d: _edit(d / "calib_imu_to_velo.txt", lambda t: t.replace("9.999976e-01", "nine")),
        "calibration",
        "non-number",
    ),
    "truncated OXTS line": (
        lambda d: _edit(d / DRIVE / "oxts/data/0000000007.txt", lambda t: t[: len(t) // 2]),
        "oxts",
        "OXTS packet has",
    ),
    "OXTS with a field too many": (
        lambda d: _edit(d / DRIVE / "oxts/data/0000000003.txt", lambda t: t.strip() + " 7\n"),
        "oxts",
        "31 fields, expected 30",
    ),
    "empty OXTS packet": (
        lambda d: (d / DRIVE / "oxts/data/0000000050.txt").write_text(""),
        "oxts",
        "0 fields, expected 30",
    ),
    "missing OXTS packet": (
        lambda d: (d / DRIVE / "oxts/data/0000000040.txt").unlink(),
        "oxts",
        "first gap at 0000000040.txt",
    ),
    "OXTS count differs from timestamps": (
        lambda d: _edit(d / DRIVE / "oxts/timestamps.txt", lambda t: "\n".join(t.splitlines()[:-3])),
        "oxts",
        "108 OXTS packets but 105 timestamps",
    ),
    "garbage timestamp": (
        lambda d: _edit(
            d / DRIVE / "oxts/timestamps.txt", lambda t: t.replace("2011-09-26 13:02:26.074347616", "yesterday")
        ),
        "oxts",
        "line 2 is not a timestamp",
    ),
    "empty timestamps file": (
        lambda d: (d / DRIVE / "oxts/timestamps.txt").write_text("\n\n"),
        "oxts",
        "timestamps file is empty",
    ),
    "malformed XML": (
        lambda d: _edit(d / DRIVE / "tracklet_labels.xml", lambda t: t.replace("</objectType>", "</objecType>", 1)),
        "tracklets",
        "malformed",
    ),
    "truncated XML": (
        lambda d: _edit(d / DRIVE / "tracklet_labels.xml", lambda t: t[: len(t) // 3]),
        "tracklets",
        "malformed",
    ),
    "empty tracklet file": (lambda d: (d / DRIVE / "tracklet_labels.xml").write_text(""), "tracklets", "malformed"),
    "unknown object type": (
        lambda d: _edit(d / DRIVE / "tracklet_labels.xml", lambda t: t.replace(">Tram<", ">Bus<")),
        "tracklets",
        "unknown objectType 'Bus'",
    ),
    "pose count disagrees": (
        lambda d: _edit(
            d / DRIVE / "tracklet_labels.xml", lambda t: t.replace("<count>14</count>", "<count>15</count>", 1)
        ),
        "tracklets",
        "says 15 items, found 14",
    ),
    "pose value not a number": (
        lambda d: _edit(
            d / DRIVE / "tracklet_labels.xml", lambda t: t.replace("<tx>25.212516037456261</tx>", "<tx>x</tx>")
        ),
        "tracklets",
        "<tx> is not a number",
    ),
    "unknown truncation value": (
        lambda d: _edit(
            d / DRIVE / "tracklet_labels.xml",
            lambda t: t.replace("<truncation>0</truncation>", "<truncation>5</truncation>", 1),
        ),
        "tracklets",
        "<truncation> has unknown value 5",
    ),
    "tracklet beyond the drive": (
        lambda d: _edit(
            d / DRIVE / "tracklet_labels.xml",
            lambda t: t.replace("<first_frame>0</first_frame>", "<first_frame>100</first_frame>", 1),
        ),
        "tracklets",
        "reaches frame 113, but the drive has 108 frames",
    ),
    "missing tracklet file": (
        lambda d: (d / DRIVE / "tracklet_labels.xml").unlink(),
        "tracklets",
        "tracklet file is missing",
    ),
    "missing frame": (
        lambda d: (d / DRIVE / "image_02/data/0000000004.png").unlink(),
        "image",
        "frame 4 of camera 2 is missing",
    ),
    "unreadable frame": (
        lambda d: (d / DRIVE / "image_02/data/0000000004.png").write_bytes(b"not a png"),
        "image",
        "not a readable image",
    ),
}

READS: dict[str, Callable] = {
    "calibration": lambda drive: drive.calibration,
    "oxts": lambda drive: drive.T_world_imu,
    "tracklets": lambda drive: drive.tracklets,
    "image": lambda drive: drive.image(4),
}


@pytest.mark.parametrize("case", list(CASES))
def test_malformed_input_is_one_clear_error(root, case):
    breaker, read, message = CASES[case]
    breaker(root / DATE)
    drive = find_drives(root)[0]
    with pytest.raises(InputError) as caught:
        READS[read](drive)
    error = caught.value
    assert message in error.message, error.one_line()
    assert error.path and Path(error.path).is_relative_to(root)
    assert "\n" not in error.one_line()


def test_blank_timestamp_lines_are_tolerated(root):
    """Trailing blank lines are dropped; a blank line inside is a frame whose time is interpolated."""
    path = root / DATE / DRIVE / "oxts/timestamps.txt"
    lines = path.read_text().splitlines()
    original = find_drives(root)[0].oxts_timestamps_ns
    lines[20] = ""
    path.write_text("\n".join(lines) + "\n\n\n")
    stamps = find_drives(root)[0].oxts_timestamps_ns
    assert len(stamps) == 108
    assert abs(int(stamps[20]) - (int(stamps[19]) + int(stamps[21])) / 2) <= 1
    assert abs(stamps[20] - original[20]) < 5_000_000  # within 5 ms of the logged time
    assert (stamps[:20] == original[:20]).all() and (stamps[21:] == original[21:]).all()


def test_no_drives(tmp_path):
    with pytest.raises(InputError, match="no KITTI raw drives"):
        find_drives(tmp_path)
    with pytest.raises(InputError, match="does not exist"):
        find_drives(tmp_path / "nowhere")


def test_no_drive_matches_the_pattern(root):
    with pytest.raises(InputError, match="no KITTI raw drives match '\\*_0002_\\*'"):
        find_drives(root, "*_0002_*")
    with pytest.raises(InputError, match="no KITTI raw drives match '\\*_0002_\\*', '\\*_0003_\\*'"):
        find_drives(root, ["*_0002_*", "*_0003_*"])


def test_several_globs_select_every_drive_any_of_them_matches(root):
    shutil.copytree(root / DATE / DRIVE, root / DATE / DRIVE.replace("0001", "0002"))
    shutil.copytree(root / DATE / DRIVE, root / DATE / DRIVE.replace("0001", "0003"))
    names = [d.name for d in find_drives(root, ["*_0001_sync", "*_0003_sync"])]
    assert names == [DRIVE, DRIVE.replace("0001", "0003")]


def test_error_types(root):
    (root / DATE / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2\n")
    with pytest.raises(KittiFormatError):
        _ = find_drives(root)[0].calibration
