"""Label one KITTI raw drive: motion decisions per track, then every frame's messages into a part MCAP."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bevmod_core import foxglove
from bevmod_core.depth import depth_message, sparse_depth
from bevmod_core.errors import InputError
from bevmod_core.geometry import make_transform
from bevmod_core.kitti import KittiDrive, Tracklet
from bevmod_core.kitti.drive import png_size, verify_png
from bevmod_core.labels import (
    FRAME_CAMERA,
    FRAME_IMU,
    FRAME_VELODYNE,
    FRAME_WORLD,
    TOPIC_BEV,
    TOPIC_CALIBRATION,
    TOPIC_DEPTH,
    TOPIC_FRONT_VIEW,
    TOPIC_IMAGE,
    TOPIC_OBJECTS,
    TOPIC_RECORDS,
    TOPIC_TF,
)
from bevmod_label.boxes import ObjectBox, fov_half_planes, grid_half_planes, object_box, overlaps
from bevmod_label.config import LabelConfig
from bevmod_label.masks import bev_layers, front_view_map
from bevmod_label.mcap_out import PART_METADATA, DriveChannels, open_part
from bevmod_label.motion import decide_motion, world_positions
from bevmod_label.overrides import Override, override_mask
from bevmod_label.stats import ClassCounts

MOVING_RGBA, STATIC_RGBA = (0.9, 0.1, 0.1, 0.6), (0.1, 0.3, 0.9, 0.6)
OUTSIDE_ALPHA = 0.2  # boxes that are not labelled (class, field of view or range) are drawn faint


@dataclass(frozen=True)
class TrackLabels:
    """The motion decision of one track, with overrides applied; arrays over the track's frames."""

    moving: np.ndarray
    speed_mps: np.ndarray
    decided_by: list[str]


@dataclass
class DriveResult:
    """What the parent needs from a labelled drive (small: it crosses the process pool)."""

    drive: str
    frames: int
    frames_with_image: int
    tracks: int
    camera: dict[str, Any]
    content_sha256: str
    counts: ClassCounts
    overrides_applied: dict[int, int] = field(default_factory=dict)  # override number -> object-frames set
    # one per track: bevmod.dataset's drives (docs/design.md, "The labels MCAP")
    decisions: list[dict[str, Any]] = field(default_factory=list)
    depth_frames: int = 0  # frames with a LiDAR depth map (0: no Velodyne scans, or depth off)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able; stored in the drive's part so that a rerun can reuse the part without relabelling."""
        return {
            "drive": self.drive,
            "frames": self.frames,
            "frames_with_image": self.frames_with_image,
            "tracks": self.tracks,
            "camera": self.camera,
            "content_sha256": self.content_sha256,
            "counts": sorted([c, m, n] for (c, m), n in self.counts.counts.items()),
            "overrides_applied": sorted([k, n] for k, n in self.overrides_applied.items()),
            "decisions": self.decisions,
            "depth_frames": self.depth_frames,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DriveResult:
        counts = ClassCounts()
        for c, m, n in data["counts"]:
            counts.counts[(c, bool(m))] = n
        values: dict[str, Any] = {**data, "counts": counts,
                                  "overrides_applied": {int(k): n for k, n in data["overrides_applied"]}}  # fmt: skip
        return cls(**values)


def decide_tracks(
    drive: KittiDrive, config: LabelConfig, overrides: list[tuple[int, Override]]
) -> tuple[list[TrackLabels], dict[int, int]]:
    """Motion decisions for every track of ``drive``; ``overrides`` are (number in the file, entry) of this drive."""
    times_s = (drive.frame_timestamps_ns() - drive.frame_timestamps_ns()[0]) / 1e9
    T_imu_velo = drive.calibration.T_imu_velo
    labels: list[TrackLabels] = []
    applied: dict[int, int] = {}
    for t in drive.tracklets:
        xy = world_positions(t, drive.T_world_imu, T_imu_velo)[:, :2]
        decision = decide_motion(times_s[t.frames], xy, config)
        moving = decision.moving.copy()
        decided_by = [decision.decided_by] * t.num_frames
        for number, o in overrides:
            if o.track_id == t.track_id:
                mask = override_mask(o, t)
                moving[mask] = o.moving
                for k in np.flatnonzero(mask):
                    decided_by[k] = "override"
                applied[number] = applied.get(number, 0) + int(mask.sum())
        labels.append(TrackLabels(moving, decision.speed_mps, decided_by))
    return labels, applied


def label_drive(
    drive: KittiDrive,
    config: LabelConfig,
    overrides: list[tuple[int, Override]],
    part_path: Path,
    content_sha256: str,
    advance: Callable[[int], None] = lambda steps: None,
) -> DriveResult:
    """Write every frame of ``drive`` into the part MCAP at ``part_path``; the drive must pass `check_drive`.

    Every camera frame is decoded on the way (a damaged PNG is an `InputError`
    naming it); where ``config.depth`` and the frame has a Velodyne scan, its
    sparse depth goes on ``/camera/depth``. ``content_sha256`` is the drive's
    `bevmod_label.drive_parts.content_sha256`, recorded with the result.
    """
    calib = drive.calibration
    image_frames = set(drive.image_frames(2))
    size = png_size(drive.image_path(min(image_frames), 2)) if image_frames else calib.image_size(2)
    P = calib.P_cam2(size)
    T_cam2_velo = calib.T_cam2_velo
    fov = fov_half_planes(P, size[0], config.near_plane_m)
    in_grid = grid_half_planes(config.grid)
    tracks, applied = decide_tracks(drive, config, overrides)
    present = _tracks_per_frame(drive.tracklets, drive.num_frames)
    stamps = drive.frame_timestamps_ns()
    scan_frames = set(drive.velodyne_frames()) if config.depth else set()
    counts = ClassCounts()
    T_cam_grid = foxglove.T_camera_grid(config.grid)
    static_tf = [(FRAME_IMU, FRAME_VELODYNE, calib.T_imu_velo), (FRAME_VELODYNE, FRAME_CAMERA, calib.T_velo_cam2)]

    with open(part_path, "wb") as stream:
        writer = open_part(stream)
        channels = DriveChannels(writer, drive.name, depth=bool(scan_frames))
        for frame in range(drive.num_frames):
            ns = int(stamps[frame])

            def put(topic: str, data: bytes, ns: int = ns, frame: int = frame) -> None:
                channels.write(topic, ns, frame, data)

            objects, boxes, labelled = [], [], []
            for t, k in present[frame]:
                box = object_box(t, k, T_cam2_velo)
                record = _object_record(t, k, box, tracks[t.track_id], fov, in_grid, config)
                objects.append(record)
                boxes.append(box)
                if record["labelled"]:
                    labelled.append((box, record["moving"]))
                    counts.add(t.object_type, record["moving"])
            masks_boxes = [b for b, _ in labelled]
            masks_moving = [m for _, m in labelled]

            put(
                TOPIC_TF,
                foxglove.frame_transforms(
                    ns, [(FRAME_WORLD, FRAME_IMU, drive.T_world_imu[frame]), *static_tf]
                ).SerializeToString(),
            )
            put(
                TOPIC_CALIBRATION,
                foxglove.camera_calibration(ns, FRAME_CAMERA, size[0], size[1], P).SerializeToString(),
            )
            if frame in image_frames:
                data = drive.image_bytes(frame, 2)
                _check_frame(drive.image_path(frame, 2), data, size)
                put(TOPIC_IMAGE, foxglove.compressed_image(ns, FRAME_CAMERA, data, "png").SerializeToString())
            if frame in scan_frames:
                put(
                    TOPIC_DEPTH,
                    depth_message(ns, FRAME_CAMERA, sparse_depth(drive.velodyne(frame), T_cam2_velo, P, size)),
                )
            put(TOPIC_OBJECTS, _scene(ns, boxes, objects).SerializeToString())
            layers = bev_layers(masks_boxes, masks_moving, config.grid)
            put(
                TOPIC_BEV,
                foxglove.uint8_grid(ns, FRAME_CAMERA, T_cam_grid, config.grid.cell, layers).SerializeToString(),
            )
            front = front_view_map(masks_boxes, masks_moving, P, size, config.near_plane_m)
            png = cv2.imencode(".png", front)[1].tobytes()
            put(TOPIC_FRONT_VIEW, foxglove.compressed_image(ns, FRAME_CAMERA, png, "png").SerializeToString())
            frame_record = {
                "drive": drive.name,
                "frame": frame,
                "timestamp_ns": ns,
                "has_image": frame in image_frames,
                "objects": objects,
            }
            put(TOPIC_RECORDS, json.dumps(frame_record, separators=(",", ":")).encode())
            advance(1)
        result = DriveResult(
            drive=drive.name,
            frames=drive.num_frames,
            frames_with_image=len(image_frames),
            tracks=len(drive.tracklets),
            camera={"P": P.reshape(-1).tolist(), "width": size[0], "height": size[1]},
            content_sha256=content_sha256,
            counts=counts,
            overrides_applied=applied,
            decisions=[_track_summary(t, tracks[t.track_id]) for t in drive.tracklets],
            depth_frames=len(scan_frames),
        )
        writer.add_metadata(PART_METADATA, {"json": json.dumps(result.to_dict(), sort_keys=True)})
        writer.finish()
    return result


def _check_frame(path: Path, data: bytes, size: tuple[int, int]) -> None:
    """A damaged or truncated PNG (`verify_png`), or one of another size, is refused naming the file."""
    width, height = verify_png(data, path)
    if (width, height) != tuple(size):
        raise InputError(f"frame is {width}x{height} but the drive's frames are {size[0]}x{size[1]}", path)


def _tracks_per_frame(tracklets: list[Tracklet], num_frames: int) -> list[list[tuple[Tracklet, int]]]:
    """For every frame, the (tracklet, index into its poses) of the tracklets present."""
    present: list[list[tuple[Tracklet, int]]] = [[] for _ in range(num_frames)]
    for t in tracklets:
        for k, frame in enumerate(t.frames):
            present[frame].append((t, k))
    return present


def _object_record(
    t: Tracklet, k: int, box: ObjectBox, track: TrackLabels, fov: list, in_grid: list, config: LabelConfig
) -> dict[str, Any]:
    footprint = box.footprint_xz
    in_fov = overlaps(footprint, fov)
    in_range = overlaps(footprint, in_grid)
    return {
        "track_id": t.track_id,
        "class": t.object_type,
        "moving": bool(track.moving[k]),
        "speed_mps": round(float(track.speed_mps[k]), 4),
        "center_cam": [round(float(v), 4) for v in box.center_cam],
        "size_lwh": [round(float(v), 4) for v in t.size_lwh],
        "yaw_cam": round(box.yaw_cam, 5),
        "distance_m": round(box.distance_m, 4),
        "in_fov": in_fov,
        "in_range": in_range,
        "labelled": in_fov and in_range and t.object_type in config.classes,
        "occlusion": int(t.occlusion[k]),
        "truncation": int(t.truncation[k]),
        "decided_by": track.decided_by[k],
    }


def _scene(ns: int, boxes: list[ObjectBox], records: list[dict[str, Any]]) -> Any:
    entities = []
    for box, rec in zip(boxes, records, strict=True):
        r, g, b, a = MOVING_RGBA if rec["moving"] else STATIC_RGBA
        l, w, h = box.size_lwh
        T_velo_center = box.T_velo_box @ make_transform(np.eye(3), [0.0, 0.0, h / 2])
        meta = {k: str(rec[k]) for k in ("class", "track_id", "moving", "labelled", "decided_by")}
        rgba = (r, g, b, a if rec["labelled"] else OUTSIDE_ALPHA)
        entities.append(
            foxglove.cube_entity(ns, FRAME_VELODYNE, str(rec["track_id"]), T_velo_center, (l, w, h), rgba, meta)
        )
    return foxglove.scene_update(ns, entities)


def _track_summary(t: Tracklet, track: TrackLabels) -> dict[str, Any]:
    return {
        "track_id": t.track_id,
        "class": t.object_type,
        "frames": [t.first_frame, t.last_frame],
        "moving_frames": int(track.moving.sum()),
        "max_speed_mps": round(float(track.speed_mps.max()), 3),
        "decided_by": sorted(set(track.decided_by)),
    }
