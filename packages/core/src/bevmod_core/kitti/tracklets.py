"""A typed parser of KITTI raw ``tracklet_labels.xml`` (boost-serialisation XML).

Special values are mapped to enums as the devkit's ``parseTrackletXML.py``
defines them. Poses are in Velodyne coordinates; (tx, ty, tz) is the centre
of the box's bottom face; rz the yaw about the Velodyne z axis.
"""

from __future__ import annotations

import enum
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevmod_core.errors import KittiFormatError

OBJECT_TYPES: tuple[str, ...] = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")
# The paper's five labelled classes, and the vehicle classes it trains on.
LABELLED_CLASSES: tuple[str, ...] = ("Car", "Van", "Truck", "Pedestrian", "Cyclist")
VEHICLE_CLASSES: tuple[str, ...] = ("Car", "Van", "Truck")


class PoseState(enum.IntEnum):
    UNSET = 0
    INTERPOLATED = 1
    LABELED = 2


class Occlusion(enum.IntEnum):
    UNSET = -1
    VISIBLE = 0
    PARTLY = 1
    FULLY = 2


class Truncation(enum.IntEnum):
    UNSET = -1
    IN_IMAGE = 0
    TRUNCATED = 1
    OUT_IMAGE = 2
    BEHIND_IMAGE = 99


@dataclass(frozen=True)
class Tracklet:
    """One object's track. Per-frame arrays have one row per frame from ``first_frame``."""

    track_id: int  # 0-based index in the XML
    object_type: str
    size_hwl: tuple[float, float, float]
    first_frame: int
    poses: np.ndarray  # (n, 6) tx, ty, tz, rx, ry, rz in Velodyne coordinates
    states: tuple[PoseState, ...]
    occlusion: tuple[Occlusion, ...]
    occlusion_kf: tuple[bool, ...]
    truncation: tuple[Truncation, ...]
    amt_occlusion: np.ndarray  # (n,) amount of occlusion, -1 where unset
    amt_border: np.ndarray  # (n, 2) amount of truncation at left / right border, -1 where unset

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def last_frame(self) -> int:
        return self.first_frame + self.num_frames - 1

    @property
    def frames(self) -> np.ndarray:
        return np.arange(self.first_frame, self.first_frame + self.num_frames)

    @property
    def size_lwh(self) -> tuple[float, float, float]:
        h, w, l = self.size_hwl
        return (l, w, h)


def _text(elem: ET.Element, tag: str, path: Path, where: str) -> str:
    child = elem.find(tag)
    if child is None or child.text is None:
        raise KittiFormatError(f"{where}: <{tag}> is missing", path)
    return child.text.strip()


def _number(elem: ET.Element, tag: str, path: Path, where: str, kind: type = float) -> float:
    text = _text(elem, tag, path, where)
    try:
        return kind(float(text)) if kind is int else kind(text)
    except ValueError:
        raise KittiFormatError(f"{where}: <{tag}> is not a number ({text[:20]!r})", path) from None


def _enum(cls: type[enum.IntEnum], value: int, tag: str, path: Path, where: str) -> enum.IntEnum:
    try:
        return cls(value)
    except ValueError:
        raise KittiFormatError(f"{where}: <{tag}> has unknown value {value}", path) from None


def _items(parent: ET.Element) -> list[ET.Element]:
    return [c for c in parent if c.tag == "item"]


def _count(parent: ET.Element, path: Path, where: str) -> int:
    return int(_number(parent, "count", path, where, int))


def read_tracklets(path: Path) -> list[Tracklet]:
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise KittiFormatError("tracklet file is missing", path) from None
    except ET.ParseError as exc:
        raise KittiFormatError(f"tracklet XML is malformed ({exc})", path) from None
    except OSError as exc:
        raise KittiFormatError(f"cannot read tracklet file: {exc.strerror or exc}", path) from None
    container = root.find("tracklets")
    if container is None:
        raise KittiFormatError("no <tracklets> element (not a KITTI tracklet file)", path)
    items = _items(container)
    if len(items) != _count(container, path, "<tracklets>"):
        raise KittiFormatError(
            f"<tracklets> says {_count(container, path, '<tracklets>')} items, found {len(items)}", path
        )
    return [_parse_tracklet(i, item, path) for i, item in enumerate(items)]


def _parse_tracklet(track_id: int, item: ET.Element, path: Path) -> Tracklet:
    where = f"tracklet {track_id}"
    object_type = _text(item, "objectType", path, where)
    if object_type not in OBJECT_TYPES:
        raise KittiFormatError(f"{where}: unknown objectType {object_type!r}", path)
    size = tuple(_number(item, tag, path, where) for tag in ("h", "w", "l"))
    first_frame = int(_number(item, "first_frame", path, where, int))
    if first_frame < 0:
        raise KittiFormatError(f"{where}: negative first_frame {first_frame}", path)
    poses_elem = item.find("poses")
    if poses_elem is None:
        raise KittiFormatError(f"{where}: <poses> is missing", path)
    pose_items = _items(poses_elem)
    if len(pose_items) != _count(poses_elem, path, where):
        raise KittiFormatError(
            f"{where}: <poses> says {_count(poses_elem, path, where)} items, found {len(pose_items)}", path
        )
    if not pose_items:
        raise KittiFormatError(f"{where}: has no poses", path)
    poses, states, occl, occl_kf, trunc, amt_occl, amt_border = [], [], [], [], [], [], []
    for k, pose in enumerate(pose_items):
        w = f"{where} pose {k}"
        poses.append([_number(pose, tag, path, w) for tag in ("tx", "ty", "tz", "rx", "ry", "rz")])
        states.append(_enum(PoseState, int(_number(pose, "state", path, w, int)), "state", path, w))
        occl.append(_enum(Occlusion, int(_number(pose, "occlusion", path, w, int)), "occlusion", path, w))
        occl_kf.append(int(_number(pose, "occlusion_kf", path, w, int)) == 1)
        trunc.append(_enum(Truncation, int(_number(pose, "truncation", path, w, int)), "truncation", path, w))
        amt_occl.append(_optional(pose, "amt_occlusion", path, w))
        amt_border.append([_optional(pose, f"amt_border_{side}", path, w) for side in "lr"])
    pose_array = np.array(poses, dtype=np.float64)
    if not np.all(np.isfinite(pose_array)) or not all(np.isfinite(size)) or min(size) <= 0:
        raise KittiFormatError(f"{where}: non-finite pose or non-positive size", path)
    return Tracklet(
        track_id=track_id,
        object_type=object_type,
        size_hwl=size,  # type: ignore[arg-type]
        first_frame=first_frame,
        poses=pose_array,
        states=tuple(states),  # type: ignore[arg-type]
        occlusion=tuple(occl),  # type: ignore[arg-type]
        occlusion_kf=tuple(occl_kf),
        truncation=tuple(trunc),  # type: ignore[arg-type]
        amt_occlusion=np.array(amt_occl, dtype=np.float64),
        amt_border=np.array(amt_border, dtype=np.float64),
    )


def _optional(pose: ET.Element, tag: str, path: Path, where: str) -> float:
    """The devkit's optional amounts: -1 where absent (older files) or unset."""
    child = pose.find(tag)
    if child is None or child.text is None:
        return -1.0
    return _number(pose, tag, path, where)
