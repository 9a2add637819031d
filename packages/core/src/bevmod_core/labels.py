"""The labels MCAP (written by ``bevmod label``): its layout, and `LabelsReader` for random access.

Layout (docs/design.md, "The labels MCAP"): one channel per topic *and drive*
(channel metadata ``{"drive": <name>}``), every message of a frame logged at
the frame's camera timestamp, zstd chunks, and the metadata record
``bevmod.dataset`` holding the grid, the label configuration, provenance,
the source drives and the statistics. Because each drive has its own
channels and a drive's timestamps strictly increase, the MCAP's own message
indexes locate any (drive, frame) without decompressing a chunk; the reader
builds that index on open and then decodes only the chunk that is asked for.

Nothing damaged is read silently (`DamagedArtifactError`, one line naming
the chunk and the frame asked for): the summary is checked against the
footer's CRC on open, the message indexes (which have no checksum) against
the summary's message counts and against each other, every chunk against its
CRC when it is decompressed, every message against the index entry that found
it, and the metadata against the CRC its writer recorded
(`bevmod_core.mcapcheck`).
"""

from __future__ import annotations

import json
import os
import struct
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bevmod_core.errors import DamagedArtifactError, InputError
from bevmod_core.geometry import camera_motion
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti.tracklets import OBJECT_TYPES
from bevmod_core.mcapcheck import check_summary, chunk_records, metadata_json

TOPIC_IMAGE = "/camera/image_02"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_TF = "/tf"
TOPIC_OBJECTS = "/objects"
TOPIC_BEV = "/bev/labels"
TOPIC_FRONT_VIEW = "/camera/labels"
TOPIC_RECORDS = "/bevmod/frame_labels"
TOPIC_DEPTH = "/camera/depth"  # sparse LiDAR depth, foxglove.RawImage 16UC1 (bevmod_core.depth); drives with scans
DATASET_METADATA = "bevmod.dataset"
RECORD_SCHEMA_NAME = "bevmod.FrameLabels"
CHANNEL_DRIVE_KEY = "drive"

# Coordinate frames named in /tf and in every message's frame_id.
FRAME_WORLD, FRAME_IMU, FRAME_VELODYNE, FRAME_CAMERA = "world", "imu", "velodyne", "camera_02"

BEV_LAYERS = ("moving", "static", "class_id")  # the uint8 layers of /bev/labels, in this order
FRONT_VIEW_BACKGROUND, FRONT_VIEW_MOVING, FRONT_VIEW_STATIC = 0, 1, 2

_OBJECT_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": [
        "track_id", "class", "moving", "speed_mps", "center_cam", "size_lwh", "yaw_cam", "distance_m",
        "in_fov", "in_range", "labelled", "occlusion", "truncation", "decided_by",
    ],
    "additionalProperties": False,
    "properties": {
        "track_id": {"type": "integer", "minimum": 0, "description": "0-based index of the tracklet in tracklet_labels.xml"},
        "class": {"type": "string", "description": "the tracklet's objectType (Car, Van, Truck, Pedestrian, ...)"},
        "moving": {"type": "boolean", "description": "the motion decision for this object in this frame"},
        "speed_mps": {"type": "number", "minimum": 0, "description": "windowed world-frame ground speed (m/s)"},
        "center_cam": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
                       "description": "centre of the 3D box in rectified camera-2 coordinates (m; x right, y down, z forward)"},
        "size_lwh": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
                     "description": "box length, width, height (m)"},
        "yaw_cam": {"type": "number", "description": "rotation about the camera y axis (rad), KITTI's rotation_y"},
        "distance_m": {"type": "number", "minimum": 0, "description": "distance of the box centre from camera 2 in the xz-plane (m)"},
        "in_fov": {"type": "boolean", "description": "the footprint overlaps camera 2's horizontal field of view"},
        "in_range": {"type": "boolean", "description": "the footprint overlaps the BEV grid"},
        "labelled": {"type": "boolean", "description": "drawn in the BEV and front-view masks (labelled class, in_fov and in_range)"},
        "occlusion": {"type": "integer", "enum": [-1, 0, 1, 2], "description": "tracklet occlusion: -1 unset, 0 visible, 1 partly, 2 fully"},
        "truncation": {"type": "integer", "enum": [-1, 0, 1, 2, 99],
                       "description": "tracklet truncation: -1 unset, 0 in image, 1 truncated, 2 out of image, 99 behind image"},
        "decided_by": {"type": "string", "enum": ["window", "static_track", "short_track", "single_frame", "override"],
                       "description": "which rule of the motion decision set `moving` (see packages/label/README.md)"},
    },
}  # fmt: skip

FRAME_LABELS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": RECORD_SCHEMA_NAME,
    "description": "The labels of one frame of a KITTI raw drive, written by `bevmod label` on /bevmod/frame_labels.",
    "type": "object",
    "required": ["drive", "frame", "timestamp_ns", "has_image", "objects"],
    "additionalProperties": False,
    "properties": {
        "drive": {"type": "string", "description": "drive folder name, e.g. 2011_09_26_drive_0001_sync"},
        "frame": {"type": "integer", "minimum": 0, "description": "frame index within the drive"},
        "timestamp_ns": {
            "type": "integer",
            "description": "the frame's camera timestamp (ns since the epoch, UTC); also the log time",
        },
        "has_image": {"type": "boolean", "description": "whether /camera/image_02 holds this frame's image"},
        "objects": {"type": "array", "items": _OBJECT_SCHEMA, "description": "every tracklet present in this frame"},
    },
}


@dataclass(frozen=True)
class FrameKey:
    drive: str
    frame: int
    timestamp_ns: int
    has_image: bool


def class_layer_value(name: str) -> int:
    """The value of class ``name`` in the BEV ``class_id`` layer: 1 + its index in KITTI's OBJECT_TYPES (0 is none)."""
    if name not in OBJECT_TYPES:
        raise ValueError(f"{name!r} is not a KITTI object type ({', '.join(OBJECT_TYPES)})")
    return 1 + OBJECT_TYPES.index(name)


@dataclass(frozen=True)
class BevLabels:
    moving: np.ndarray  # bool (rows, cols)
    static: np.ndarray  # bool (rows, cols)
    class_id: np.ndarray  # uint8 (rows, cols): 0 none, else `class_layer_value` of the object's class

    def of_classes(self, classes: Sequence[str] | None) -> tuple[np.ndarray, np.ndarray]:
        """The moving and static cells of ``classes`` (every labelled class for None)."""
        if classes is None:
            return self.moving, self.static
        chosen = np.isin(self.class_id, [class_layer_value(name) for name in classes])
        return self.moving & chosen, self.static & chosen


@dataclass(frozen=True)
class CameraInfo:
    P: np.ndarray  # 3x4 projection of rectified camera-2 points at the stored image size
    width: int
    height: int


@dataclass(frozen=True)
class _ChunkPlace:
    start: int  # file offset of the chunk record
    length: int
    compression: str
    uncompressed_size: int


_MESSAGE_OPCODE, _MESSAGE_INDEX_OPCODE = 0x05, 0x07
_EVERY_FRAME = (TOPIC_TF, TOPIC_BEV, TOPIC_FRONT_VIEW)  # topics with a message for every frame (images may lack one)
REMAKE = "the file is damaged: make it again with `bevmod label KITTI_ROOT --out FILE`"


class LabelsReader:
    """Random access to a labels MCAP by (drive, frame). Use as a context manager.

    Reads with ``os.pread``, so one reader may be shared by processes forked
    from its owner (e.g. DataLoader workers); pickling reopens the file.
    """

    def __init__(self, path: Path, cache_chunks: int = 8):
        self.path = Path(path)
        self._cache_size = cache_chunks
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._fd: int | None = None
        self._open_and_index()

    # --- lifecycle ------------------------------------------------------

    def __enter__(self) -> LabelsReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "cache_size": self._cache_size}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["path"], state["cache_size"])  # type: ignore[misc]

    # --- the public interface ---------------------------------------------

    def record(self, drive: str, frame: int) -> dict[str, Any]:
        """The frame's `bevmod.FrameLabels` record."""
        return json.loads(self._payload(drive, TOPIC_RECORDS, frame))

    def image(self, drive: str, frame: int) -> np.ndarray:
        """Camera 2's frame as RGB uint8 (H, W, 3)."""
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        if not self._key(drive, frame).has_image:
            raise InputError(f"{drive} frame {frame} has no image (has_image is false)", self.path)
        data = CompressedImage.FromString(self._payload(drive, TOPIC_IMAGE, frame)).data
        bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{drive} frame {frame}: image is not a readable PNG/JPEG", self.path)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def bev(self, drive: str, frame: int) -> BevLabels:
        from foxglove_schemas_protobuf.Grid_pb2 import Grid

        from bevmod_core.foxglove import grid_layers

        layers = grid_layers(Grid.FromString(self._payload(drive, TOPIC_BEV, frame)))
        return BevLabels(moving=layers["moving"] > 0, static=layers["static"] > 0, class_id=layers["class_id"].copy())

    def front_view(self, drive: str, frame: int) -> np.ndarray:
        """uint8 (H, W): 0 background, 1 moving, 2 static, at the stored image size."""
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        data = CompressedImage.FromString(self._payload(drive, TOPIC_FRONT_VIEW, frame)).data
        label = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if label is None:
            raise InputError(f"{drive} frame {frame}: front-view map is not a readable PNG", self.path)
        return label

    def has_depth(self, drive: str, frame: int) -> bool:
        """Whether the frame has a LiDAR depth map (False for drives without Velodyne scans)."""
        key = self._key(drive, frame)
        return key.timestamp_ns in self._places.get((drive, TOPIC_DEPTH), {})

    def depth(self, drive: str, frame: int) -> np.ndarray:
        """float32 (H, W) LiDAR depth in metres at the stored image size, 0 where there is no return.

        The nearest Velodyne return per pixel, camera-2 z (`bevmod_core.depth`); see `has_depth`.
        """
        from bevmod_core.depth import depth_from_message

        if not self.has_depth(drive, frame):
            raise InputError(f"{drive} frame {frame} has no depth (its drive has no Velodyne scan for it)", self.path)
        try:
            return depth_from_message(self._payload(drive, TOPIC_DEPTH, frame))
        except ValueError as exc:
            raise InputError(f"{drive} frame {frame}: depth image is damaged ({exc})", self.path) from None

    def T_world_camera(self, drive: str, frame: int) -> np.ndarray:
        """Camera 2's pose in the drive's world frame (the IMU at frame 0), from the frame's ``/tf`` message."""
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

        from bevmod_core.foxglove import transform_matrix

        message = FrameTransforms.FromString(self._payload(drive, TOPIC_TF, frame))
        T = {(t.parent_frame_id, t.child_frame_id): transform_matrix(t) for t in message.transforms}
        chain = [(FRAME_WORLD, FRAME_IMU), (FRAME_IMU, FRAME_VELODYNE), (FRAME_VELODYNE, FRAME_CAMERA)]
        if any(link not in T for link in chain):
            raise InputError(f"{drive} frame {frame}: /tf lacks world -> camera transforms", self.path)
        return T[chain[0]] @ T[chain[1]] @ T[chain[2]]

    def camera_motion(self, drive: str, frame: int) -> np.ndarray:
        """Camera 2's motion from frame - 1 to ``frame`` (`bevmod_core.geometry.camera_motion`), from their poses."""
        try:
            return camera_motion(self.T_world_camera(drive, frame - 1), self.T_world_camera(drive, frame))
        except DamagedArtifactError:
            raise
        except InputError as exc:
            raise InputError(
                f"{drive} frame {frame} has no camera motion: {exc.message}",
                self.path,
                hint="a network with ego-motion inputs needs both frames' poses",
            ) from None

    def camera(self, drive: str) -> CameraInfo:
        try:
            cam = self.dataset["drives"][drive]["camera"]
        except KeyError:
            raise InputError(f"no drive {drive!r} in the labels", self.path) from None
        return CameraInfo(
            P=np.array(cam["P"], dtype=np.float64).reshape(3, 4), width=int(cam["width"]), height=int(cam["height"])
        )

    @property
    def drives(self) -> list[str]:
        return sorted(self._timestamps)

    def __len__(self) -> int:
        return len(self.frames)

    # --- index ------------------------------------------------------------

    def _open_and_index(self) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                check_summary(f, self.path, REMAKE)
                reader = SeekingReader(f)
                summary = reader.get_summary()
                metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        except FileNotFoundError:
            raise InputError("labels file does not exist", self.path) from None
        except (McapError, ValueError, EOFError, struct.error, UnicodeDecodeError) as exc:
            raise InputError(f"not a readable MCAP file ({exc})", self.path, hint=REMAKE) from None
        if summary is None or not summary.chunk_indexes:
            raise InputError("MCAP has no summary or chunk index (was it written completely?)", self.path)
        if DATASET_METADATA not in metadata:
            raise InputError(
                f"not a bevmod labels MCAP (no '{DATASET_METADATA}' metadata)",
                self.path,
                hint="make one with `bevmod label`",
            )
        self.dataset: dict[str, Any] = metadata_json(metadata[DATASET_METADATA], DATASET_METADATA, self.path, REMAKE)
        try:
            self.artifact_id: str = self.dataset["provenance"]["artifact_id"]
            self.grid = BEVGrid.from_dict(self.dataset["grid"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DamagedArtifactError(
                f"damaged: the '{DATASET_METADATA}' metadata lacks its grid or provenance ({exc})", self.path, REMAKE
            ) from None
        self._fd = os.open(self.path, os.O_RDONLY)

        channel_of = {
            cid: (ch.metadata.get(CHANNEL_DRIVE_KEY, ""), ch.topic)
            for cid, ch in summary.channels.items()
            if ch.topic in (TOPIC_IMAGE, TOPIC_BEV, TOPIC_FRONT_VIEW, TOPIC_RECORDS, TOPIC_TF, TOPIC_DEPTH)
        }
        self._channel_ids = {key: cid for cid, key in channel_of.items()}
        self._chunks = [
            _ChunkPlace(ci.chunk_start_offset, ci.chunk_length, ci.compression, ci.uncompressed_size)
            for ci in summary.chunk_indexes
        ]
        # (drive, topic) -> {log_time: (chunk number, offset of the message in the chunk's records)}
        places: dict[tuple[str, str], dict[int, tuple[int, int]]] = {key: {} for key in channel_of.values()}
        counts = dict.fromkeys(channel_of, 0)
        for number, ci in enumerate(summary.chunk_indexes):
            wanted = {cid: off for cid, off in ci.message_index_offsets.items() if cid in channel_of}
            if not wanted:
                continue
            begin = ci.chunk_start_offset + ci.chunk_length
            block = self._read(begin, ci.message_index_length)
            for channel_id, offset in wanted.items():
                index = self._message_index(block, offset - begin, channel_id, number)
                times, offsets = index[:, 0], index[:, 1]
                if len(index) and (
                    times.min() < ci.message_start_time
                    or times.max() > ci.message_end_time
                    or offsets.max() >= ci.uncompressed_size
                ):
                    raise self._damaged(f"the message index of chunk {number} points outside the chunk", number)
                target = places[channel_of[channel_id]]
                for log_time, at in index:
                    target[int(log_time)] = (number, int(at))
                counts[channel_id] += len(index)
        # The message indexes carry no checksum: each channel must list as many distinct times as the statistics
        # (in the summary, which its CRC covers) count messages, and every topic's times must be frames' times.
        stats = summary.statistics.channel_message_counts if summary.statistics is not None else {}
        for channel_id, key in channel_of.items():
            if channel_id in stats and not stats[channel_id] == counts[channel_id] == len(places[key]):
                raise self._damaged(f"the message index of {key[1]} of drive {key[0]} does not match the statistics")
        self._places = places
        # A drive's frames are its record messages in time order (timestamps strictly increase within a drive).
        self._timestamps = {
            drive: sorted(entries) for (drive, topic), entries in places.items() if topic == TOPIC_RECORDS
        }
        for (drive, topic), entries in places.items():
            frame_times = set(self._timestamps.get(drive, ()))
            if (topic in _EVERY_FRAME and set(entries) != frame_times) or not set(entries) <= frame_times:
                raise self._damaged(f"the message index of {topic} of drive {drive} lists times no frame has")
        keys: list[FrameKey] = []
        for drive in sorted(self._timestamps):
            expected = self.dataset.get("drives", {}).get(drive, {}).get("frames")
            if expected != len(self._timestamps[drive]):
                raise InputError(
                    f"drive {drive} has {len(self._timestamps[drive])} records, metadata says {expected}", self.path
                )
            images = places.get((drive, TOPIC_IMAGE), {})
            keys.extend(FrameKey(drive, i, t, t in images) for i, t in enumerate(self._timestamps[drive]))
        self.frames: list[FrameKey] = keys
        self._keys = {(k.drive, k.frame): k for k in keys}

    def _message_index(self, block: bytes, at: int, channel_id: int, chunk: int) -> np.ndarray:
        """The (n, 2) uint64 [log_time, offset] entries of the MessageIndex record at ``at`` in ``block``."""
        if not 0 <= at <= len(block) - 15 or block[at] != _MESSAGE_INDEX_OPCODE:
            raise self._damaged(f"the message index of chunk {chunk} is not where the chunk index says", chunk)
        length, found, entries_len = struct.unpack_from("<QHI", block, at + 1)
        if found != channel_id or length != 6 + entries_len or entries_len % 16 or at + 9 + length > len(block):
            raise self._damaged(f"the message index of chunk {chunk} is malformed", chunk)
        return np.frombuffer(block, dtype="<u8", count=entries_len // 8, offset=at + 15).reshape(-1, 2)

    def _damaged(self, what: str, chunk: int | None = None, frame: tuple[str, int] | None = None) -> InputError:
        where = ""
        if chunk is not None:
            place = self._chunks[chunk]
            where = f" (chunk {chunk}, bytes {place.start}-{place.start + place.length})"
        if frame is not None:
            where += f", reading drive {frame[0]} frame {frame[1]}"
        return DamagedArtifactError(f"damaged: {what}{where}", self.path, hint=REMAKE)

    def _key(self, drive: str, frame: int) -> FrameKey:
        try:
            return self._keys[(drive, int(frame))]
        except KeyError:
            raise InputError(f"no frame {frame} of drive {drive!r} in the labels", self.path) from None

    # --- reading ----------------------------------------------------------

    def _read(self, offset: int, length: int) -> bytes:
        if self._fd is None:
            raise InputError("labels reader is closed", self.path)
        data = os.pread(self._fd, length, offset)
        if len(data) != length:
            raise InputError(f"file ends early (wanted {length} bytes at {offset})", self.path)
        return data

    def _payload(self, drive: str, topic: str, frame: int) -> bytes:
        key = self._key(drive, frame)
        try:
            number, offset = self._places[(drive, topic)][key.timestamp_ns]
        except KeyError:
            raise InputError(f"no {topic} message for {drive} frame {frame}", self.path) from None
        records = self._chunk_records(number, (drive, frame))
        # The index has no checksum of its own: the message it points at must be the one it says.
        if offset + 31 <= len(records) and records[offset] == _MESSAGE_OPCODE:
            length, channel_id, _, log_time = struct.unpack_from("<QHIQ", records, offset + 1)
            if (
                channel_id == self._channel_ids[(drive, topic)]
                and log_time == key.timestamp_ns
                and 22 <= length <= len(records) - offset - 9
            ):
                body = offset + 9
                return records[body + 22 : body + length]  # channel id 2, sequence 4, log time 8, publish time 8
        raise self._damaged(f"the message index of chunk {number} points at no {topic} message", number, (drive, frame))

    def _chunk_records(self, number: int, frame: tuple[str, int]) -> bytes:
        """The uncompressed records of chunk ``number``, checked against the chunk's CRC."""
        cached = self._cache.get(number)
        if cached is not None:
            self._cache.move_to_end(number)
            return cached
        place = self._chunks[number]
        try:
            records = chunk_records(self._read(place.start, place.length), place.compression, place.uncompressed_size)
        except ValueError as exc:
            raise self._damaged(str(exc), number, frame) from None
        self._cache[number] = records
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return records
