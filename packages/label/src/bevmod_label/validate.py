"""What a drive must have before it can be labelled; each problem is one `BevmodError` line."""

from __future__ import annotations

import numpy as np

from bevmod_core.errors import BevmodError, InputError, KittiFormatError
from bevmod_core.kitti import KittiDrive


def check_drive(drive: KittiDrive) -> BevmodError | None:
    """The first problem that stops ``drive`` from being labelled, or None.

    Checked: calibration present and complete, OXTS readable, tracklets present
    and inside the drive's frames, camera-2 images and timestamps no more than
    the OXTS frames, frame timestamps strictly increasing. Fewer images than
    frames is fine (those frames are labelled with ``has_image`` false).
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
