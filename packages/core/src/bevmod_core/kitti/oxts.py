"""KITTI raw OXTS (GPS/IMU) packets, timestamps, and ego poses.

Poses follow the devkit (``convertOxtsToPose.m``; pykitti ``utils.py``): a
Mercator projection with its scale from the first frame's latitude, rotation
``Rz(yaw) Ry(pitch) Rx(roll)``; the world frame is the IMU pose at frame 0.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from bevmod_core.errors import KittiFormatError
from bevmod_core.geometry import invert, make_transform, rot_x, rot_y, rot_z

EARTH_RADIUS_M = 6378137.0

OXTS_FIELDS: tuple[str, ...] = (
    "lat", "lon", "alt", "roll", "pitch", "yaw",
    "vn", "ve", "vf", "vl", "vu",
    "ax", "ay", "az", "af", "al", "au",
    "wx", "wy", "wz", "wf", "wl", "wu",
    "pos_accuracy", "vel_accuracy",
    "navstat", "numsats", "posmode", "velmode", "orimode",
)  # fmt: skip
FIELD_INDEX = {name: i for i, name in enumerate(OXTS_FIELDS)}


def read_oxts_packet(path: Path) -> np.ndarray:
    """One ``oxts/data/NNNNNNNNNN.txt`` file as a float64 vector of the 30 fields, checked by `check_packet`."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise KittiFormatError("OXTS packet is missing", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KittiFormatError(f"cannot read OXTS packet: {getattr(exc, 'strerror', None) or exc}", path) from None
    parts = text.split()
    if len(parts) != len(OXTS_FIELDS):
        raise KittiFormatError(f"OXTS packet has {len(parts)} fields, expected {len(OXTS_FIELDS)}", path)
    try:
        packet = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        raise KittiFormatError("OXTS packet holds a non-number", path) from None
    check_packet(packet, path)
    return packet


# Physical ranges of the pose fields; angles get a little slack for rounding in the written text.
ANGLE_SLACK = 1e-3
FIELD_RANGES: dict[str, tuple[float, float, str]] = {
    "lat": (-90.0, 90.0, "degrees, exclusive: the Mercator projection has no poles"),
    "lon": (-180.0, 180.0, "degrees"),
    "alt": (-1000.0, 10000.0, "metres above sea level"),
    "roll": (-np.pi - ANGLE_SLACK, np.pi + ANGLE_SLACK, "radians"),
    "pitch": (-np.pi / 2 - ANGLE_SLACK, np.pi / 2 + ANGLE_SLACK, "radians"),
    "yaw": (-np.pi - ANGLE_SLACK, np.pi + ANGLE_SLACK, "radians"),
}


def check_packet(packet: np.ndarray, path: Path) -> None:
    """Refuse a packet whose values cannot be a real pose: a non-finite field, or a pose field out of range.

    A nan or inf would otherwise flow silently into the ego poses (a nan
    latitude at frame 0 moves every world trajectory) and change the labels.
    """
    bad = np.flatnonzero(~np.isfinite(packet))
    if len(bad):
        name = OXTS_FIELDS[bad[0]]
        raise KittiFormatError(f"OXTS field '{name}' is {packet[bad[0]]}: every field must be a finite number", path)
    for name, (low, high, unit) in FIELD_RANGES.items():
        value = packet[FIELD_INDEX[name]]
        inside = low < value < high if name == "lat" else low <= value <= high
        if not inside:
            raise KittiFormatError(
                f"OXTS field '{name}' is {value:g}, outside its physical range {low:g}..{high:g} ({unit})", path
            )


def read_oxts(oxts_dir: Path, count: int | None = None) -> np.ndarray:
    """All packets of a drive as an (N, 30) array; columns named by ``OXTS_FIELDS``."""
    data_dir = Path(oxts_dir) / "data"
    files = sorted(data_dir.glob("*.txt"))
    if not files:
        raise KittiFormatError("no OXTS packets found", data_dir)
    names = [f.name for f in files]
    expected = [f"{i:010d}.txt" for i in range(len(files))]
    if names != expected:
        missing = next(e for e, n in zip(expected, names, strict=True) if e != n)
        raise KittiFormatError(f"OXTS packets are not numbered 0..{len(files) - 1} (first gap at {missing})", data_dir)
    if count is not None and count != len(files):
        raise KittiFormatError(f"{len(files)} OXTS packets but {count} timestamps", data_dir)
    return np.stack([read_oxts_packet(f) for f in files])


def parse_timestamp_ns(text: str) -> int:
    """``2011-09-26 13:02:25.964389445`` (UTC) to integer nanoseconds since the epoch."""
    stamp, _, frac = text.strip().partition(".")
    seconds = dt.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.timezone.utc).timestamp()
    if frac and not frac.isdigit():
        raise ValueError(text)
    return int(seconds) * 1_000_000_000 + int((frac + "000000000")[:9] or 0)


def format_timestamp_ns(ns: int) -> str:
    """Inverse of `parse_timestamp_ns`, in KITTI's nine-digit format."""
    seconds, frac = divmod(int(ns), 1_000_000_000)
    stamp = dt.datetime.fromtimestamp(seconds, tz=dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    return f"{stamp}.{frac:09d}"


def read_timestamps(path: Path) -> np.ndarray:
    """A ``timestamps.txt`` as int64 nanoseconds.

    Some real drives have blank lines: trailing ones are dropped; one inside
    the file stands for a frame whose time was not logged and is filled by
    linear interpolation from its neighbours (so frame indices stay aligned).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise KittiFormatError("timestamps file is missing", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KittiFormatError(f"cannot read timestamps file: {getattr(exc, 'strerror', None) or exc}", path) from None
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise KittiFormatError("timestamps file is empty", path)
    stamps = np.full(len(lines), -1, dtype=np.int64)
    for i, line in enumerate(lines):
        if line.strip():
            try:
                stamps[i] = parse_timestamp_ns(line)
            except ValueError:
                raise KittiFormatError(f"line {i + 1} is not a timestamp ({line.strip()[:40]!r})", path) from None
    known = np.flatnonzero(stamps >= 0)
    if len(known) < len(stamps):
        if len(known) < 2:
            raise KittiFormatError("too few timestamps to fill its blank lines", path)
        gaps = np.flatnonzero(stamps < 0)
        base = stamps[known[0]]  # interpolate offsets: float64 cannot hold epoch nanoseconds exactly
        offsets = np.interp(gaps, known, (stamps[known] - base).astype(np.float64))
        stamps[gaps] = base + np.round(offsets).astype(np.int64)
    return stamps


def mercator_scale(lat0_deg: float) -> float:
    return float(np.cos(np.deg2rad(lat0_deg)))


def T_mercator_imu(packet: np.ndarray, scale: float) -> np.ndarray:
    """IMU pose in the Mercator frame (x east, y north, z up) for one packet."""
    lat, lon, alt, roll, pitch, yaw = packet[:6]
    tx = scale * EARTH_RADIUS_M * np.deg2rad(lon)
    ty = scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0))
    R = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
    return make_transform(R, [tx, ty, alt])


def ego_poses(packets: np.ndarray) -> np.ndarray:
    """(N, 4, 4) ``T_world_imu`` per frame, world = the IMU pose at frame 0."""
    scale = mercator_scale(packets[0, FIELD_INDEX["lat"]])
    poses = np.stack([T_mercator_imu(p, scale) for p in packets])
    T_world_mercator = invert(poses[0])
    return np.einsum("ij,njk->nik", T_world_mercator, poses)


def latlon_from_mercator(tx: np.ndarray, ty: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse Mercator: (lat, lon) in degrees from projected metres."""
    lon = np.rad2deg(np.asarray(tx) / (scale * EARTH_RADIUS_M))
    lat = 2.0 * np.rad2deg(np.arctan(np.exp(np.asarray(ty) / (scale * EARTH_RADIUS_M)))) - 90.0
    return lat, lon
