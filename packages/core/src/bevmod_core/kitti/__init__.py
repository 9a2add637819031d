"""Readers of the KITTI raw devkit layout: calibration, OXTS, tracklets, camera frames, velodyne scans."""

from bevmod_core.kitti.calib import Calibration, read_calibration, scale_projection
from bevmod_core.kitti.drive import DriveId, KittiDrive, find_drives
from bevmod_core.kitti.oxts import OXTS_FIELDS, ego_poses, read_oxts, read_timestamps
from bevmod_core.kitti.tracklets import (
    LABELLED_CLASSES,
    OBJECT_TYPES,
    VEHICLE_CLASSES,
    Occlusion,
    PoseState,
    Tracklet,
    Truncation,
    read_tracklets,
)

__all__ = [
    "LABELLED_CLASSES",
    "OBJECT_TYPES",
    "OXTS_FIELDS",
    "VEHICLE_CLASSES",
    "Calibration",
    "DriveId",
    "KittiDrive",
    "Occlusion",
    "PoseState",
    "Tracklet",
    "Truncation",
    "ego_poses",
    "find_drives",
    "read_calibration",
    "read_oxts",
    "read_timestamps",
    "read_tracklets",
    "scale_projection",
]
