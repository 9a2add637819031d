"""Foxglove protobuf messages for bevmod's MCAP artifacts, built from numpy values.

Only the standard ``foxglove.*`` schemas are used, so Foxglove shows the files
without extensions. Each builder takes the message's time in nanoseconds; the
schema of a message class, as MCAP stores it, comes from `protobuf_schema`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from bevmod_core.geometry import make_transform, rot_x
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti.calib import KITTI_CAMERA_HEIGHT

RGBA = tuple[float, float, float, float]


def protobuf_schema(message_class: type[Message]) -> tuple[str, bytes]:
    """(schema name, serialized FileDescriptorSet): what an MCAP schema record of encoding ``protobuf`` holds."""
    return message_class.DESCRIPTOR.full_name, build_file_descriptor_set(message_class).SerializeToString()


def timestamp(ns: int) -> Timestamp:
    stamp = Timestamp()
    stamp.FromNanoseconds(int(ns))
    return stamp


def quaternion(R: np.ndarray) -> Quaternion:
    """Unit quaternion of a 3x3 rotation matrix (Shepperd's method: divide by the largest component)."""
    R = np.asarray(R, dtype=np.float64)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = ((R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s)
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = ((R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = ((R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s)
    w, x, y, z = (float(v) for v in q)
    return Quaternion(w=w, x=x, y=y, z=z)


def rotation_matrix(q: Quaternion) -> np.ndarray:
    """Inverse of `quaternion`: the 3x3 rotation of a unit quaternion."""
    w, x, y, z = q.w, q.x, q.y, q.z
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform_matrix(transform: FrameTransform) -> np.ndarray:
    """A FrameTransform as the 4x4 ``T_parent_child``."""
    T = np.eye(4)
    T[:3, :3] = rotation_matrix(transform.rotation)
    T[:3, 3] = (transform.translation.x, transform.translation.y, transform.translation.z)
    return T


def T_camera_grid(grid: BEVGrid, height: float = KITTI_CAMERA_HEIGHT) -> np.ndarray:
    """Pose of a BEV grid's cell (0, 0) corner in the camera frame, for a foxglove.Grid message.

    Foxglove lays a grid's columns along its pose's x axis and rows along its
    y axis; BEV row 0 is the far edge, so the grid's y axis is the camera's -z
    and its normal the camera's +y (down). The grid lies on the road, ``height``
    below the camera, so that labels and predictions overlay in a 3D panel.
    """
    return make_transform(rot_x(-np.pi / 2), [grid.x_min, height, grid.z_max])


def pose(T: np.ndarray) -> Pose:
    """A 4x4 rigid transform as a Foxglove pose."""
    x, y, z = (float(v) for v in T[:3, 3])
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=quaternion(T[:3, :3]))


def compressed_image(ns: int, frame_id: str, data: bytes, image_format: str) -> CompressedImage:
    return CompressedImage(timestamp=timestamp(ns), frame_id=frame_id, data=data, format=image_format)


def camera_calibration(ns: int, frame_id: str, width: int, height: int, P: np.ndarray) -> CameraCalibration:
    """Calibration of a rectified camera: no distortion, R = I, K the left 3x3 of P."""
    P = np.asarray(P, dtype=np.float64)
    return CameraCalibration(
        timestamp=timestamp(ns),
        frame_id=frame_id,
        width=int(width),
        height=int(height),
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=[float(v) for v in P[:, :3].reshape(-1)],
        R=[float(v) for v in np.eye(3).reshape(-1)],
        P=[float(v) for v in P.reshape(-1)],
    )


def frame_transforms(ns: int, transforms: Sequence[tuple[str, str, np.ndarray]]) -> FrameTransforms:
    """``(parent, child, T_parent_child)`` triples as one FrameTransforms message."""
    message = FrameTransforms()
    for parent, child, T in transforms:
        p = pose(T)
        message.transforms.append(
            FrameTransform(
                timestamp=timestamp(ns),
                parent_frame_id=parent,
                child_frame_id=child,
                translation=p.position,
                rotation=p.orientation,
            )
        )
    return message


def cube_entity(
    ns: int,
    frame_id: str,
    entity_id: str,
    T_frame_box: np.ndarray,
    size_xyz: Sequence[float],
    rgba: RGBA,
    metadata: Mapping[str, str] | None = None,
) -> SceneEntity:
    """One box as a scene entity; ``T_frame_box`` places the box's centre."""
    sx, sy, sz = (float(v) for v in size_xyz)
    r, g, b, a = rgba
    return SceneEntity(
        timestamp=timestamp(ns),
        frame_id=frame_id,
        id=entity_id,
        frame_locked=False,
        metadata=[KeyValuePair(key=k, value=v) for k, v in (metadata or {}).items()],
        cubes=[CubePrimitive(pose=pose(T_frame_box), size=Vector3(x=sx, y=sy, z=sz), color=Color(r=r, g=g, b=b, a=a))],
    )


def scene_update(ns: int, entities: Sequence[SceneEntity]) -> SceneUpdate:
    """Replace the whole scene: delete every earlier entity, then add ``entities``."""
    return SceneUpdate(
        deletions=[SceneEntityDeletion(timestamp=timestamp(ns), type=SceneEntityDeletion.Type.ALL)],
        entities=list(entities),
    )


def uint8_grid(
    ns: int, frame_id: str, T_frame_grid: np.ndarray, cell_size: float, layers: Mapping[str, np.ndarray]
) -> Grid:
    """A grid of interleaved uint8 layers, each (rows, cols); row 0 and column 0 sit at the pose's origin."""
    names = list(layers)
    stacked = np.stack([np.asarray(layers[n], dtype=np.uint8) for n in names], axis=-1)
    _, cols, depth = stacked.shape
    return Grid(
        timestamp=timestamp(ns),
        frame_id=frame_id,
        pose=pose(T_frame_grid),
        column_count=cols,
        cell_size=Vector2(x=float(cell_size), y=float(cell_size)),
        row_stride=cols * depth,
        cell_stride=depth,
        fields=[
            PackedElementField(name=n, offset=i, type=PackedElementField.NumericType.UINT8) for i, n in enumerate(names)
        ],
        data=stacked.tobytes(),
    )


def grid_layers(grid: Grid) -> dict[str, np.ndarray]:
    """Inverse of `uint8_grid`: each layer as a (rows, cols) uint8 array (views into the message's bytes)."""
    if any(f.type != PackedElementField.NumericType.UINT8 for f in grid.fields):
        raise ValueError("grid_layers reads uint8 layers only")
    rows = np.frombuffer(grid.data, dtype=np.uint8).reshape(-1, grid.row_stride)
    cells = rows[:, : grid.column_count * grid.cell_stride].reshape(len(rows), grid.column_count, grid.cell_stride)
    return {f.name: cells[:, :, f.offset] for f in grid.fields}
