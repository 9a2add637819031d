"""Sparse LiDAR depth in camera 2: a Velodyne scan projected into the image, and its 16-bit encoding.

The projection is KITTI's own: ``T_cam2_velo`` (``R_rect_00 @ T_cam0_velo``
plus camera 2's baseline, `bevmod_core.kitti.Calibration`) into the rectified
camera-2 frame, points at ``z <= NEAR_M`` dropped, then ``P`` (``P_rect_02``
scaled to the stored image size). Pixel centres sit at integer coordinates,
so a point at ``(u, v)`` falls in pixel ``(floor(u + 0.5), floor(v + 0.5))``.
Where several points fall in one pixel the nearest wins (a z-buffer). Depth
is the point's z in the rectified camera-2 frame, in metres; 0 means no return.

Stored as KITTI's depth-completion benchmark stores it (Uhrig et al., 3DV
2017): uint16 ``round(depth_m * 256)``, 0 = no return, so 1/256 m steps up
to 255.99 m. In the labels MCAP it is a ``foxglove.RawImage`` of encoding
``16UC1`` (little-endian, as Foxglove reads it).
"""

from __future__ import annotations

import numpy as np

NEAR_M = 0.1  # points at or behind this depth are dropped (behind the camera, or on its glass)
DEPTH_SCALE = 256.0  # stored value per metre
DEPTH_ENCODING = "16UC1"
MAX_STORED = np.iinfo(np.uint16).max


def project_points(points_velo: np.ndarray, T_cam2_velo: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(uv (N, 2) pixel coordinates, z (N,) camera depth in metres) of Velodyne points, float64, none dropped."""
    p_cam = _to_camera(points_velo, T_cam2_velo)
    return _pixels(p_cam, P), p_cam[:, 2]


def _to_camera(points_velo: np.ndarray, T_cam2_velo: np.ndarray) -> np.ndarray:
    return _affine(np.asarray(points_velo)[:, :3], T_cam2_velo[:3, :3], T_cam2_velo[:3, 3])


def _pixels(p_cam: np.ndarray, P: np.ndarray) -> np.ndarray:
    uvw = _affine(p_cam, P[:, :3], P[:, 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[:, :2] / uvw[:, 2:3]


def _affine(points: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``points @ A.T + b`` in float64, column by column: a BLAS product of a (N, 3) array spawns threads that
    crawl on a loaded machine (55 ms against 4.6 ms here for a scan of 124,000 points at a load average of 5)."""
    columns = [points[:, k].astype(np.float64) for k in range(3)]
    out = np.empty((len(points), 3))
    for row in range(3):
        out[:, row] = columns[0] * A[row, 0] + columns[1] * A[row, 1] + columns[2] * A[row, 2] + b[row]
    return out


def sparse_depth(
    points_velo: np.ndarray, T_cam2_velo: np.ndarray, P: np.ndarray, size: tuple[int, int], near_m: float = NEAR_M
) -> np.ndarray:
    """float32 (H, W) depth in metres of the nearest return per pixel, 0 where there is none.

    ``points_velo``: (N, 3 or 4) x, y, z[, reflectance] in the Velodyne frame;
    ``P``: the 3x4 projection of rectified camera-2 points at ``size`` (width, height).
    """
    width, height = size
    depth = np.zeros((height, width), dtype=np.float32)
    if len(points_velo) == 0:
        return depth
    points_velo = np.asarray(points_velo)
    points_velo = points_velo[np.isfinite(points_velo[:, :3]).all(axis=1)]  # a damaged point is no return
    p_cam = _to_camera(points_velo, T_cam2_velo)
    p_cam = p_cam[p_cam[:, 2] > near_m]
    uv = _pixels(p_cam, P)
    col = np.floor(uv[:, 0] + 0.5)
    row = np.floor(uv[:, 1] + 0.5)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    pixel = row[inside].astype(np.int64) * width + col[inside].astype(np.int64)
    z = p_cam[inside, 2]
    # z-buffer: sort by pixel, then depth; the first of each pixel's run is its nearest return
    order = np.lexsort((z, pixel))
    pixel, z = pixel[order], z[order]
    first = np.ones(len(pixel), dtype=bool)
    first[1:] = pixel[1:] != pixel[:-1]
    depth.reshape(-1)[pixel[first]] = z[first]
    return depth


def encode_depth(depth_m: np.ndarray) -> np.ndarray:
    """uint16 ``round(depth * 256)``; depths beyond 255.99 m are clipped to the largest value."""
    depth_m = np.asarray(depth_m)
    stored = np.zeros(depth_m.shape, dtype=np.uint16)
    returns = depth_m > 0  # sparse: most pixels have no return, so only these are converted
    stored[returns] = np.minimum(np.round(depth_m[returns].astype(np.float64) * DEPTH_SCALE), MAX_STORED)
    return stored


def decode_depth(stored: np.ndarray) -> np.ndarray:
    """float32 metres from the stored uint16 values (0 stays 0: no return)."""
    return (np.asarray(stored, dtype=np.float32) / np.float32(DEPTH_SCALE)).astype(np.float32)


def depth_message(ns: int, frame_id: str, depth_m: np.ndarray) -> bytes:
    """A serialized ``foxglove.RawImage`` (``16UC1``, little-endian) of a depth map in metres."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from bevmod_core.foxglove import timestamp

    stored = encode_depth(depth_m).astype("<u2")
    height, width = stored.shape
    message = RawImage(
        timestamp=timestamp(ns),
        frame_id=frame_id,
        width=width,
        height=height,
        encoding=DEPTH_ENCODING,
        step=2 * width,
        data=stored.tobytes(),
    )
    return message.SerializeToString()


def depth_from_message(data: bytes) -> np.ndarray:
    """Inverse of `depth_message`: float32 (H, W) metres, 0 where there is no return."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    message = RawImage.FromString(data)
    if message.encoding != DEPTH_ENCODING:
        raise ValueError(f"depth image has encoding {message.encoding!r}, expected {DEPTH_ENCODING}")
    rows = np.frombuffer(message.data, dtype="<u2").reshape(message.height, message.step // 2)
    return decode_depth(rows[:, : message.width])
