"""KITTI raw calibration: ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``, ``calib_imu_to_velo.txt``.

KITTI's own names (``P_rect_02``, ``R_rect_00``) stay where the files are
parsed; everything derived is a ``T_<to>_<from>`` transform. The rectified
camera-2 frame is the devkit's: ``T_cam2_velo = T_cam2_rect0 @ R_rect_00 @ T_cam0_velo``
where ``T_cam2_rect0`` shifts by ``P_rect_02[0, 3] / P_rect_02[0, 0]`` along x.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevmod_core.errors import KittiFormatError
from bevmod_core.geometry import invert, make_transform

CAM_TO_CAM = "calib_cam_to_cam.txt"
VELO_TO_CAM = "calib_velo_to_cam.txt"
IMU_TO_VELO = "calib_imu_to_velo.txt"
KITTI_CAMERA_HEIGHT = 1.65  # metres from the road to the cameras, KITTI's setup (Geiger et al., IJRR 2013)

# Keys that hold text, not numbers.
_TEXT_KEYS = {"calib_time"}


def read_calib_file(path: Path) -> dict[str, np.ndarray]:
    """Parse a ``key: v1 v2 ...`` calibration file into float arrays."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise KittiFormatError("calibration file is missing", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KittiFormatError(f"cannot read calibration file: {exc}", path) from None
    values: dict[str, np.ndarray] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise KittiFormatError(f"line {number} has no 'key:' ({line.strip()[:40]!r})", path)
        key = key.strip()
        if key in _TEXT_KEYS:
            continue
        try:
            values[key] = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            raise KittiFormatError(f"line {number} ({key}) holds a non-number", path) from None
        if not np.isfinite(values[key]).all():
            raise KittiFormatError(f"line {number} ({key}) holds a non-finite value (nan or inf)", path)
    if not values:
        raise KittiFormatError("calibration file is empty", path)
    return values


ROTATION_TOLERANCE = 1e-3  # |R R^T - I| and |det R - 1|: KITTI prints 7 digits, so real files are within 1e-7


def _rotation(values: dict[str, np.ndarray], key: str, path: Path) -> np.ndarray:
    """A 3x3 rotation; one that is not orthonormal (or is a reflection) is refused: transforms would shear."""
    R = _take(values, key, (3, 3), path)
    error = max(np.abs(R @ R.T - np.eye(3)).max(), abs(np.linalg.det(R) - 1.0))
    if error > ROTATION_TOLERANCE:
        raise KittiFormatError(
            f"calibration key '{key}' is not a rotation (orthonormal, det +1): off by {error:.2g}", path
        )
    return R


def _projection(values: dict[str, np.ndarray], key: str, path: Path) -> np.ndarray:
    """A rectified 3x4 projection: positive focal lengths and a third row [0, 0, 1, t] (depth is camera z)."""
    P = _take(values, key, (3, 4), path)
    if not (P[0, 0] > 0 and P[1, 1] > 0):
        raise KittiFormatError(
            f"calibration key '{key}' has focal lengths {P[0, 0]:g}, {P[1, 1]:g}; both must be > 0", path
        )
    if np.abs(P[2, :3] - [0.0, 0.0, 1.0]).max() > ROTATION_TOLERANCE:
        raise KittiFormatError(f"calibration key '{key}' is not a rectified projection (third row 0 0 1 t)", path)
    return P


def _image_size(values: dict[str, np.ndarray], key: str, path: Path) -> np.ndarray:
    size = _take(values, key, (2,), path)
    if not (size >= 1).all():
        raise KittiFormatError(f"calibration key '{key}' is an image size of {size.tolist()}; both must be >= 1", path)
    return size


def _take(values: dict[str, np.ndarray], key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    if key not in values:
        raise KittiFormatError(f"calibration key '{key}' is missing", path)
    v = values[key]
    if v.size != int(np.prod(shape)):
        raise KittiFormatError(f"calibration key '{key}' has {v.size} values, expected {int(np.prod(shape))}", path)
    return v.reshape(shape)


@dataclass(frozen=True)
class Calibration:
    """Everything in one date folder's three calibration files, plus derived transforms."""

    P_rect: dict[int, np.ndarray]  # camera index -> 3x4 rectified projection
    R_rect: dict[int, np.ndarray]  # camera index -> 3x3 rectifying rotation
    S_rect: dict[int, np.ndarray]  # camera index -> (width, height) after rectification
    S: dict[int, np.ndarray]  # camera index -> (width, height) raw
    K: dict[int, np.ndarray]  # camera index -> 3x3 raw intrinsics
    D: dict[int, np.ndarray]  # camera index -> 5 distortion coefficients
    R: dict[int, np.ndarray]  # camera index -> 3x3 rotation cam0 -> cam i (raw)
    T: dict[int, np.ndarray]  # camera index -> translation cam0 -> cam i (raw)
    T_cam0_velo: np.ndarray  # velodyne -> unrectified camera 0
    T_velo_imu: np.ndarray  # IMU/OXTS -> velodyne

    @property
    def T_cam2_velo(self) -> np.ndarray:
        """Velodyne -> rectified camera 2."""
        P2 = self.P_rect[2]
        T_cam2_rect0 = make_transform(np.eye(3), [P2[0, 3] / P2[0, 0], 0.0, 0.0])
        R_rect_00 = make_transform(self.R_rect[0], np.zeros(3))
        return T_cam2_rect0 @ R_rect_00 @ self.T_cam0_velo

    @property
    def T_cam2_imu(self) -> np.ndarray:
        return self.T_cam2_velo @ self.T_velo_imu

    @property
    def T_imu_velo(self) -> np.ndarray:
        return invert(self.T_velo_imu)

    @property
    def T_velo_cam2(self) -> np.ndarray:
        return invert(self.T_cam2_velo)

    def image_size(self, camera: int = 2) -> tuple[int, int]:
        """(width, height) of the rectified images the calibration describes."""
        w, h = self.S_rect[camera]
        return round(w), round(h)

    def P_cam2(self, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """``P_rect_02`` as the projection of points in the rectified camera-2 frame.

        ``P_rect_02`` maps rectified camera-0 points; in the camera-2 frame the x
        shift is already applied, so the projection is ``K2 [I | t]`` with the
        residual (tiny) y/z offsets kept. Scaled to ``image_size`` (width, height)
        when the images are stored at another size than ``S_rect_02``.
        """
        P = self.P_rect[2].copy()
        P[0, 3] = 0.0  # fx * baseline, which T_cam2_velo already applies
        if image_size is not None:
            P = scale_projection(P, self.image_size(2), image_size)
        return P

    def K_cam2(self, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """Rectified intrinsics of camera 2, scaled to ``image_size`` if given."""
        return self.P_cam2(image_size)[:, :3].copy()


def scale_projection(P: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Scale a 3x4 projection from images of ``from_size`` to ``to_size`` (both (width, height)).

    Pixel centres are kept aligned: u' = (u + 0.5) * s - 0.5.
    """
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    A = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]], dtype=np.float64)
    return A @ P


def _rigid_from(values: dict[str, np.ndarray], path: Path) -> np.ndarray:
    return make_transform(_rotation(values, "R", path), _take(values, "T", (3,), path))


def read_calibration(date_dir: Path) -> Calibration:
    """Read the three calibration files of a KITTI raw date folder.

    Values are checked as well as parsed: every number finite, every rotation
    orthonormal, every rectified projection with positive focal lengths, every
    image size positive; each problem is a `KittiFormatError` naming file and key.
    """
    date_dir = Path(date_dir)
    cam_path = date_dir / CAM_TO_CAM
    cam = read_calib_file(cam_path)
    velo_path = date_dir / VELO_TO_CAM
    imu_path = date_dir / IMU_TO_VELO
    cameras = range(4)
    return Calibration(
        P_rect={i: _projection(cam, f"P_rect_0{i}", cam_path) for i in cameras},
        R_rect={i: _rotation(cam, f"R_rect_0{i}", cam_path) for i in cameras},
        S_rect={i: _image_size(cam, f"S_rect_0{i}", cam_path) for i in cameras},
        S={i: _image_size(cam, f"S_0{i}", cam_path) for i in cameras},
        K={i: _take(cam, f"K_0{i}", (3, 3), cam_path) for i in cameras},
        D={i: _take(cam, f"D_0{i}", (5,), cam_path) for i in cameras},
        R={i: _rotation(cam, f"R_0{i}", cam_path) for i in cameras},
        T={i: _take(cam, f"T_0{i}", (3,), cam_path) for i in cameras},
        T_cam0_velo=_rigid_from(read_calib_file(velo_path), velo_path),
        T_velo_imu=_rigid_from(read_calib_file(imu_path), imu_path),
    )
