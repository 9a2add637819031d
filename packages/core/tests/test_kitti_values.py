"""Values that parse but cannot be real are refused: non-finite or impossible OXTS fields, broken calibrations,
files that exist but cannot be read. Each case edits a copy of the real sample and expects one `KittiFormatError`
naming the file and what is wrong (before this, a nan latitude at frame 0 silently turned drive 0001's moving
cyclists static)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bevmod_core.errors import InputError, KittiFormatError
from bevmod_core.kitti import find_drives
from bevmod_core.kitti.oxts import FIELD_INDEX

DATE = "2011_09_26"
DRIVE = f"{DATE}_drive_0001_sync"


@pytest.fixture
def root(kitti_sample, tmp_path) -> Path:
    """A writable copy of the sample's calibration, OXTS and tracklets."""
    dst = tmp_path / "kitti"
    (dst / DATE / DRIVE).mkdir(parents=True)
    for f in (kitti_sample / DATE).glob("calib_*.txt"):
        shutil.copy(f, dst / DATE / f.name)
    shutil.copytree(kitti_sample / DATE / DRIVE / "oxts", dst / DATE / DRIVE / "oxts")
    return dst


def set_field(root: Path, frame: int, field: str, value: str) -> Path:
    path = root / DATE / DRIVE / "oxts" / "data" / f"{frame:010d}.txt"
    values = path.read_text().split()
    values[FIELD_INDEX[field]] = value
    path.write_text(" ".join(values) + "\n")
    return path


OXTS_CASES = [
    # (frame, field, value, what the message says)
    (37, "yaw", "nan", "'yaw' is nan"),
    (37, "yaw", "inf", "'yaw' is inf"),
    (0, "lat", "nan", "'lat' is nan"),
    (5, "lon", "-inf", "'lon' is -inf"),
    (12, "vf", "nan", "'vf' is nan"),  # a field the poses do not use is still a damaged packet
    (3, "lat", "90", "'lat' is 90, outside its physical range"),
    (3, "lat", "-123.5", "'lat' is -123.5, outside"),
    (3, "lon", "181", "'lon' is 181, outside"),
    (3, "yaw", "3.2", "'yaw' is 3.2, outside"),
    (3, "roll", "-4", "'roll' is -4, outside"),
    (3, "pitch", "1.6", "'pitch' is 1.6, outside"),
    (3, "alt", "25000", "'alt' is 25000, outside"),
]


@pytest.mark.parametrize(("frame", "field", "value", "message"), OXTS_CASES)
def test_impossible_oxts_values_are_refused_naming_packet_and_field(root, frame, field, value, message):
    packet = set_field(root, frame, field, value)
    with pytest.raises(KittiFormatError) as caught:
        find_drives(root)[0].T_world_imu  # noqa: B018
    assert message in caught.value.message
    assert caught.value.path == str(packet)
    assert "\n" not in caught.value.one_line()


def test_angles_at_their_limits_are_accepted(root):
    """pi and -pi (as printed, with rounding) are real headings, pi/2 a real pitch; the poses stay finite."""
    set_field(root, 10, "yaw", "3.1415927")
    set_field(root, 11, "yaw", "-3.1415927")
    set_field(root, 12, "pitch", "1.5707964")
    poses = find_drives(root)[0].T_world_imu
    assert np.isfinite(poses).all()


def calib_edit(name: str, key: str, change: Callable[[np.ndarray], np.ndarray]) -> Callable[[Path], Path]:
    def edit(root: Path) -> Path:
        path = root / DATE / name
        lines = []
        for line in path.read_text().splitlines():
            if line.startswith(key + ":"):
                values = np.array([float(v) for v in line.split(":", 1)[1].split()])
                line = f"{key}: " + " ".join(f"{v:e}" for v in change(values))
            lines.append(line)
        path.write_text("\n".join(lines) + "\n")
        return path

    return edit


def with_value(index: int, value: float) -> Callable[[np.ndarray], np.ndarray]:
    def change(values: np.ndarray) -> np.ndarray:
        values = values.copy()
        values[index] = value
        return values

    return change


CALIB_CASES = {
    "nan in P_rect_02": (calib_edit("calib_cam_to_cam.txt", "P_rect_02", with_value(2, np.nan)), "non-finite"),
    "inf in T of velo_to_cam": (calib_edit("calib_velo_to_cam.txt", "T", with_value(1, np.inf)), "non-finite"),
    "nan in an unused key": (calib_edit("calib_cam_to_cam.txt", "D_01", with_value(0, np.nan)), "non-finite"),
    "R_rect_00 scaled": (calib_edit("calib_cam_to_cam.txt", "R_rect_00", lambda v: v * 1.01), "not a rotation"),
    "R of velo_to_cam sheared": (
        calib_edit("calib_velo_to_cam.txt", "R", with_value(1, 0.2)),
        "calibration key 'R' is not a rotation",
    ),
    "R of imu_to_velo a reflection": (
        calib_edit("calib_imu_to_velo.txt", "R", lambda v: -v),
        "not a rotation (orthonormal, det +1)",
    ),
    "negative focal length": (calib_edit("calib_cam_to_cam.txt", "P_rect_02", with_value(0, -721.5)), "focal lengths"),
    "zero focal length": (calib_edit("calib_cam_to_cam.txt", "P_rect_00", with_value(5, 0.0)), "focal lengths"),
    "not a rectified projection": (
        calib_edit("calib_cam_to_cam.txt", "P_rect_02", with_value(8, 0.5)),
        "not a rectified projection",
    ),
    "zero image size": (calib_edit("calib_cam_to_cam.txt", "S_rect_02", with_value(1, 0.0)), "image size"),
}


@pytest.mark.parametrize("case", list(CALIB_CASES))
def test_impossible_calibration_values_are_refused_naming_file_and_key(root, case):
    edit, message = CALIB_CASES[case]
    path = edit(root)
    with pytest.raises(KittiFormatError) as caught:
        find_drives(root)[0].calibration  # noqa: B018
    assert message in caught.value.message, caught.value.one_line()
    assert caught.value.path == str(path)


def test_the_real_calibration_passes_with_room_to_spare(root):
    calibration = find_drives(root)[0].calibration
    for R in [*calibration.R_rect.values(), calibration.T_cam0_velo[:3, :3], calibration.T_velo_imu[:3, :3]]:
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-6  # the refusal threshold is 1e-3


needs_non_root = pytest.mark.skipif(
    os.geteuid() == 0, reason="root reads files whatever their permissions: cannot make an unreadable file"
)


@needs_non_root
@pytest.mark.parametrize(
    ("relative", "read", "message"),
    [
        (f"{DRIVE}/oxts/data/0000000004.txt", lambda d: d.T_world_imu, "cannot read OXTS packet"),
        (f"{DRIVE}/oxts/timestamps.txt", lambda d: d.num_frames, "cannot read timestamps file"),
        ("calib_velo_to_cam.txt", lambda d: d.calibration, "cannot read calibration file"),
    ],
)
def test_a_file_that_cannot_be_read_is_one_error_naming_it(root, relative, read, message):
    path = root / DATE / relative
    path.chmod(0)
    with pytest.raises(InputError) as caught:
        read(find_drives(root)[0])
    assert message in caught.value.message and caught.value.path == str(path)


def test_a_packet_that_is_not_a_file_is_one_error_naming_it(root):
    """The same refusal as an unreadable packet, made where the tests run as root: a folder in the packet's place."""
    path = root / DATE / DRIVE / "oxts" / "data" / "0000000004.txt"
    path.unlink()
    path.mkdir()
    with pytest.raises(InputError) as caught:
        find_drives(root)[0].T_world_imu  # noqa: B018
    assert "cannot read OXTS packet" in caught.value.message and caught.value.path == str(path)
