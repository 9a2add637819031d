"""A KITTI raw drive: ``<root>/<date>/<date>_drive_<NNNN>_sync/`` with lazy access to its files."""

from __future__ import annotations

import fnmatch
import re
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from bevmod_core.errors import InputError, KittiFormatError
from bevmod_core.kitti.calib import Calibration, read_calibration
from bevmod_core.kitti.oxts import ego_poses, read_oxts, read_timestamps
from bevmod_core.kitti.tracklets import Tracklet, read_tracklets

DRIVE_DIR = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(\d{4})_sync$")
SENSOR_DIRS = ("image_00", "image_01", "image_02", "image_03", "oxts", "velodyne_points")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
VELODYNE_POINT_BYTES = 16  # x, y, z, reflectance as float32


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's header (its first 24 bytes); anything else is an `InputError` naming the file.

    Catches what decoding would refuse at a fraction of its cost: an empty file,
    bytes that are not a PNG, a file that cannot be read.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError as exc:
        raise InputError(f"cannot read frame: {exc.strerror or exc}", path) from None
    if not head:
        raise InputError("frame is an empty file (0 bytes), not a PNG", path)
    if head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise InputError("frame is not a PNG (its first bytes are not a PNG header)", path)
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if width == 0 or height == 0:
        raise InputError(f"frame is a PNG of {width}x{height} pixels", path)
    return width, height


def verify_png(data: bytes, path: Path) -> tuple[int, int]:
    """(width, height) of a whole, undamaged PNG, else an `InputError` naming ``path``.

    Walks the chunks from the header to IEND and checks each one's CRC-32:
    truncation or any flipped byte fails it, as decoding would, at a tenth of
    decoding's cost and without a decoder printing to stderr. (A CRC cannot
    catch an encoder that wrote wrong pixels; nothing short of the source can.)
    """
    if data[:8] != PNG_SIGNATURE:
        raise InputError("frame is not a PNG (its first bytes are not a PNG header)", path)
    view = memoryview(data)
    position, header, has_data = 8, b"", False
    while True:
        if position + 12 > len(data):
            raise InputError("frame is a truncated PNG (it ends before its IEND chunk)", path)
        length = int.from_bytes(view[position : position + 4], "big")
        end = position + 8 + length
        if end + 4 > len(data):
            raise InputError("frame is a truncated PNG (it ends inside a chunk)", path)
        kind = bytes(view[position + 4 : position + 8])
        if zlib.crc32(view[position + 4 : end]) != int.from_bytes(view[end : end + 4], "big"):
            raise InputError(f"frame is a damaged PNG (its {kind.decode('latin-1')} chunk fails its CRC)", path)
        if kind == b"IHDR":
            header = bytes(view[position + 8 : end])
        has_data |= kind == b"IDAT"
        if kind == b"IEND":
            break
        position = end + 4
    if len(header) != 13 or not has_data:
        raise InputError("frame is a damaged PNG (no image header or no image data)", path)
    return int.from_bytes(header[0:4], "big"), int.from_bytes(header[4:8], "big")


@dataclass(frozen=True)
class DriveId:
    date: str
    number: str

    @property
    def name(self) -> str:
        """The drive's folder name, e.g. ``2011_09_26_drive_0001_sync``."""
        return f"{self.date}_drive_{self.number}_sync"

    def __str__(self) -> str:
        return self.name


class KittiDrive:
    """One synchronised KITTI raw drive. Files are read when first asked for."""

    def __init__(self, root: Path, drive: DriveId):
        self.root = Path(root)
        self.id = drive
        self.date_dir = self.root / drive.date
        self.path = self.date_dir / drive.name
        if not self.path.is_dir():
            raise InputError("drive folder does not exist", self.path)

    @classmethod
    def from_path(cls, path: Path) -> KittiDrive:
        path = Path(path)
        match = DRIVE_DIR.match(path.name)
        if not match:
            raise InputError("not a KITTI raw drive folder (expected <date>_drive_<NNNN>_sync)", path)
        return cls(path.parent.parent, DriveId(match.group(1), match.group(2)))

    def __repr__(self) -> str:
        return f"KittiDrive({self.path})"

    @property
    def name(self) -> str:
        return self.id.name

    @cached_property
    def calibration(self) -> Calibration:
        return read_calibration(self.date_dir)

    @cached_property
    def oxts_timestamps_ns(self) -> np.ndarray:
        return read_timestamps(self.path / "oxts" / "timestamps.txt")

    @cached_property
    def oxts(self) -> np.ndarray:
        """(N, 30) OXTS packets; columns named by ``OXTS_FIELDS``."""
        return read_oxts(self.path / "oxts", count=len(self.oxts_timestamps_ns))

    @property
    def num_frames(self) -> int:
        """Frames of the drive, as the OXTS stream counts them (every sensor is synchronised to it)."""
        return len(self.oxts_timestamps_ns)

    @cached_property
    def T_world_imu(self) -> np.ndarray:
        """(N, 4, 4) ego poses, world = the IMU pose at frame 0."""
        return ego_poses(self.oxts)

    @property
    def tracklet_path(self) -> Path:
        return self.path / "tracklet_labels.xml"

    @cached_property
    def tracklets(self) -> list[Tracklet]:
        tracklets = read_tracklets(self.tracklet_path)
        for t in tracklets:
            if t.last_frame >= self.num_frames:
                raise KittiFormatError(
                    f"tracklet {t.track_id} ({t.object_type}) reaches frame {t.last_frame}, "
                    f"but the drive has {self.num_frames} frames",
                    self.tracklet_path,
                )
        return tracklets

    def sensors(self) -> list[str]:
        """The sensor folders present, with a timestamps file."""
        return [s for s in SENSOR_DIRS if (self.path / s / "timestamps.txt").is_file()]

    # --- camera frames ---------------------------------------------------

    def image_path(self, frame: int, camera: int = 2) -> Path:
        return self.path / f"image_0{camera}" / "data" / f"{frame:010d}.png"

    def image_frames(self, camera: int = 2) -> list[int]:
        """Indices of the frames whose image file exists."""
        data = self.path / f"image_0{camera}" / "data"
        return sorted(int(p.stem) for p in data.glob("*.png") if p.stem.isdigit()) if data.is_dir() else []

    def image_timestamps_ns(self, camera: int = 2) -> np.ndarray:
        return read_timestamps(self.path / f"image_0{camera}" / "timestamps.txt")

    def image(self, frame: int, camera: int = 2) -> np.ndarray:
        """The frame as an RGB uint8 array (H, W, 3) (grey (H, W) for cameras 0 and 1)."""
        path = self.image_path(frame, camera)
        if not path.is_file():
            raise InputError(f"frame {frame} of camera {camera} is missing", path)
        flags = cv2.IMREAD_GRAYSCALE if camera < 2 else cv2.IMREAD_COLOR
        image = cv2.imread(str(path), flags)
        if image is None:
            raise InputError(f"frame {frame} is not a readable image", path)
        return image if camera < 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def image_bytes(self, frame: int, camera: int = 2) -> bytes:
        path = self.image_path(frame, camera)
        if not path.is_file():
            raise InputError(f"frame {frame} of camera {camera} is missing", path)
        try:
            return path.read_bytes()
        except OSError as exc:
            raise InputError(f"cannot read frame {frame}: {exc.strerror or exc}", path) from None

    def image_size(self, camera: int = 2) -> tuple[int, int] | None:
        """(width, height) of the stored images, from the first one; None without images."""
        frames = self.image_frames(camera)
        if not frames:
            return None
        h, w = self.image(frames[0], camera).shape[:2]
        return (w, h)

    def frame_timestamps_ns(self) -> np.ndarray:
        """One timestamp per frame: camera 2's where it has one, else the Velodyne's, else the OXTS'.

        Real drives may ship fewer camera timestamps than frames (the sample has
        6 of 108); the other frames fall back sensor by sensor.
        """
        stamps = self.oxts_timestamps_ns.copy()
        for sensor in ("velodyne_points", "image_02"):
            path = self.path / sensor / "timestamps.txt"
            if path.is_file():
                s = read_timestamps(path)[: len(stamps)]
                stamps[: len(s)] = s
        return stamps

    # --- velodyne ----------------------------------------------------------

    def velodyne_path(self, frame: int) -> Path:
        return self.path / "velodyne_points" / "data" / f"{frame:010d}.bin"

    def velodyne_frames(self) -> list[int]:
        """Indices of the frames whose Velodyne scan file exists."""
        data = self.path / "velodyne_points" / "data"
        return sorted(int(p.stem) for p in data.glob("*.bin") if p.stem.isdigit()) if data.is_dir() else []

    def velodyne(self, frame: int) -> np.ndarray:
        """(N, 4) float32 x, y, z, reflectance in the Velodyne frame."""
        path = self.velodyne_path(frame)
        if not path.is_file():
            raise InputError(f"velodyne scan {frame} is missing", path)
        try:
            raw = np.fromfile(path, dtype="<f4")
        except OSError as exc:
            raise InputError(f"cannot read velodyne scan {frame}: {exc.strerror or exc}", path) from None
        if raw.size % 4:
            raise KittiFormatError(f"velodyne scan has {raw.size} floats, not a multiple of 4", path)
        return raw.reshape(-1, 4)


def find_drives(root: Path, pattern: str | Sequence[str] = "*") -> list[KittiDrive]:
    """Every ``<date>/<date>_drive_<NNNN>_sync`` under a KITTI raw root whose name matches ``pattern`` (or any of
    several globs)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("KITTI raw root does not exist", root)
    patterns = [pattern] if isinstance(pattern, str) else list(pattern)
    drives = []
    for date_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for path in sorted(date_dir.iterdir()):
            match = DRIVE_DIR.match(path.name)
            if match and match.group(1) == date_dir.name and path.is_dir() and matches(path.name, patterns):
                drives.append(KittiDrive(root, DriveId(match.group(1), match.group(2))))
    if not drives:
        wanted = ", ".join(repr(p) for p in patterns)
        what = "no KITTI raw drives" if patterns == ["*"] else f"no KITTI raw drives match {wanted}"
        raise InputError(f"{what} (expected <root>/<date>/<date>_drive_<NNNN>_sync/)", root)
    return drives


def matches(name: str, patterns: Sequence[str]) -> bool:
    """Whether a drive name matches any of the globs (`--drives`, repeatable)."""
    return any(fnmatch.fnmatch(name, p) for p in patterns)
