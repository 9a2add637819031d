"""What a drive must have before it can be labelled; each problem is one `BevmodError` line."""

from __future__ import annotations

import numpy as np

from bevmod_core.errors import BevmodError, InputError, KittiFormatError
from bevmod_core.kitti import KittiDrive
from bevmod_core.kitti.drive import VELODYNE_POINT_BYTES, png_size


def check_drive(drive: KittiDrive, depth: bool = True) -> BevmodError | None:
    """The first problem that stops ``drive`` from being labelled, or None.

    Checked: calibration present, complete and physically possible, OXTS
    readable with finite values in range, tracklets present and inside the
    drive's frames, camera-2 images and timestamps no more than the OXTS
    frames, every camera-2 frame a readable PNG of the drive's one size (from
    its header; labelling decodes it), frame timestamps strictly increasing,
    and with ``depth`` every Velodyne scan readable, whole points, inside the
    drive's frames. Fewer images than frames is fine (those frames are labelled
    with ``has_image`` false), so is a drive without scans (labelled without depth).
    """
    try:
        drive.calibration  # noqa: B018 (reading it is the check)
        n = drive.num_frames
        drive.T_world_imu  # noqa: B018
        if not drive.tracklet_path.is_file():
            raise InputError(
                "no tracklet_labels.xml: a drive without tracklets cannot be labelled", drive.tracklet_path
            )
        drive.tracklets  # noqa: B018 (also checks that every tracklet lies inside the drive's frames)
        _check_images(drive, n)
        _check_frames(drive)
        if depth:
            _check_scans(drive, n)
        stamps = drive.frame_timestamps_ns()
        backwards = np.flatnonzero(np.diff(stamps) <= 0)
        if len(backwards):
            raise KittiFormatError(f"frame timestamps do not increase at frame {backwards[0] + 1}", drive.path)
    except BevmodError as exc:
        return exc
    return None


def _check_images(drive: KittiDrive, num_frames: int) -> None:
    image_dir = drive.path / "image_02"
    stamps_path = image_dir / "timestamps.txt"
    frames = drive.image_frames(2)
    stamps = len(drive.image_timestamps_ns(2)) if stamps_path.is_file() else 0
    if stamps > num_frames:
        raise KittiFormatError(f"image_02 has {stamps} timestamps but oxts has {num_frames} packets", stamps_path)
    if frames and frames[-1] >= num_frames:
        raise KittiFormatError(
            f"image_02 holds frame {frames[-1]} but oxts has {num_frames} packets (0..{num_frames - 1})",
            image_dir / "data",
        )
    if frames and frames[-1] >= stamps:
        raise KittiFormatError(
            f"image_02 holds frame {frames[-1]} but its timestamps.txt has {stamps} lines", stamps_path
        )


def _check_frames(drive: KittiDrive) -> None:
    """Every camera-2 frame is a readable PNG, all of one size: an empty, foreign or odd-sized frame is named."""
    first: tuple[int, tuple[int, int]] | None = None
    for frame in drive.image_frames(2):
        path = drive.image_path(frame, 2)
        size = png_size(path)
        if first is None:
            first = (frame, size)
        elif size != first[1]:
            (w, h), (w0, h0) = size, first[1]
            raise InputError(f"frame is {w}x{h} but frame {first[0]} of the drive is {w0}x{h0}", path)


def _check_scans(drive: KittiDrive, num_frames: int) -> None:
    frames = drive.velodyne_frames()
    if frames and frames[-1] >= num_frames:
        raise KittiFormatError(
            f"velodyne_points holds scan {frames[-1]} but oxts has {num_frames} packets",
            drive.velodyne_path(frames[-1]),
        )
    for frame in frames:
        path = drive.velodyne_path(frame)
        try:
            with open(path, "rb"):
                pass
            size = path.stat().st_size
        except OSError as exc:
            raise InputError(f"cannot read velodyne scan: {exc.strerror or exc}", path) from None
        if size % VELODYNE_POINT_BYTES:
            raise KittiFormatError(
                f"velodyne scan has {size} bytes, not whole points of {VELODYNE_POINT_BYTES} bytes (x, y, z, reflectance)",
                path,
            )
