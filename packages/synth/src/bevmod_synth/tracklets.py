"""KITTI-style tracklets from the rendering: who is annotated when, with what occlusion, truncation and noise.

As in KITTI raw, an object is annotated from the first to the last frame in
which it is seen in camera 2 within range (in between it may be hidden, then
its occlusion says so). Annotators placed boxes on keyframes and the tool
interpolated the frames between (state 2 and 1); the noise follows that
pattern: an error drawn at each keyframe (a few centimetres across the line
of sight, up to a decimetre or two along it for far objects, a degree or two of yaw) and
interpolated between keyframes; each track's box size is off by a few percent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevmod_core.geometry import box_corners, invert
from bevmod_core.kitti.tracklets import Occlusion, PoseState, Truncation
from bevmod_synth.camera import NEAR, Camera, CameraFrame
from bevmod_synth.config import FULL_SIZE
from bevmod_synth.scene import DriveScene

MAX_RANGE_M = 80.0  # farther than this from the Velodyne, an object is not annotated
MIN_VISIBLE_PX = 30  # pixels (at 1242x375) an object needs to count as seen
PARTLY_BELOW, FULLY_BELOW = 0.8, 0.2  # visible fractions that make occlusion PARTLY / FULLY


@dataclass
class Visibility:
    """Per agent and frame, what camera 2 saw of it."""

    visible_px: np.ndarray  # (A, F) pixels of the agent in the id buffer, in 1242x375 pixels
    fraction: np.ndarray  # (A, F) visible / unoccluded pixels, 0 where none
    truncation: np.ndarray  # (A, F) Truncation
    border: np.ndarray  # (A, F, 2) fraction of the projected box beyond the left / right image border
    distance: np.ndarray  # (A, F) m from the Velodyne, in its xy plane

    @classmethod
    def empty(cls, agents: int, frames: int) -> Visibility:
        return cls(
            np.zeros((agents, frames)),
            np.zeros((agents, frames)),
            np.full((agents, frames), int(Truncation.OUT_IMAGE)),
            np.zeros((agents, frames, 2)),
            np.full((agents, frames), np.inf),
        )

    def record(
        self,
        frame: int,
        scene: DriveScene,
        camera: Camera,
        T_cam_map: np.ndarray,
        T_velo_map: np.ndarray,
        shot: CameraFrame,
    ) -> None:
        """Fill column ``frame`` from a rendered frame."""
        w, h = camera.size
        px_scale = FULL_SIZE[0] * FULL_SIZE[1] / (w * h)
        counts = np.bincount(shot.owner[shot.owner >= 0], minlength=len(scene.tracks))
        for i, agent in enumerate(scene.traffic.agents):
            T_map_obj = scene.T_map_object(i, frame)
            self.distance[i, frame] = float(np.hypot(*(T_velo_map @ T_map_obj[:, 3])[:2]))
            self.visible_px[i, frame] = counts[i] * px_scale
            silhouette = shot.silhouette.get(i, 0)
            self.fraction[i, frame] = counts[i] / silhouette if silhouette else 0.0
            corners = box_corners(np.array(agent.model.size_lwh)) @ T_map_obj[:3, :3].T + T_map_obj[:3, 3]
            self.truncation[i, frame], self.border[i, frame] = _truncation(
                camera, corners @ T_cam_map[:3, :3].T + T_cam_map[:3, 3]
            )

    def seen(self) -> np.ndarray:
        return (self.visible_px >= MIN_VISIBLE_PX) & (self.distance <= MAX_RANGE_M)


def _truncation(camera: Camera, corners_cam: np.ndarray) -> tuple[int, np.ndarray]:
    w, h = camera.size
    depth = corners_cam[:, 2]
    if depth.max() < NEAR:
        return int(Truncation.BEHIND_IMAGE), np.zeros(2)
    uv, _ = camera.project(corners_cam[depth >= NEAR])
    u0, u1, v0, v1 = uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()
    if u1 < -0.5 or u0 > w - 0.5 or v1 < -0.5 or v0 > h - 0.5:
        return int(Truncation.OUT_IMAGE), np.zeros(2)
    width = max(u1 - u0, 1e-6)
    border = np.array([max(-0.5 - u0, 0.0), max(u1 - (w - 0.5), 0.0)]) / width
    cut = depth.min() < NEAR or border.any() or v0 < -0.5 or v1 > h - 0.5
    return int(Truncation.TRUNCATED if cut else Truncation.IN_IMAGE), np.clip(border, 0, 1)


@dataclass(frozen=True)
class Annotation:
    """One tracklet as it is written, plus the agent it annotates."""

    agent: int
    object_type: str
    size_hwl: tuple[float, float, float]
    first_frame: int
    poses: np.ndarray  # (n, 6) tx ty tz rx ry rz, Velodyne frame, noise included
    true_poses: np.ndarray  # (n, 6) the same without noise
    states: np.ndarray  # (n,) PoseState
    occlusion: np.ndarray  # (n,) Occlusion
    keyframe: np.ndarray  # (n,) bool
    truncation: np.ndarray  # (n,) Truncation
    amt_occlusion: np.ndarray  # (n,) occluded fraction
    amt_border: np.ndarray  # (n, 2)

    @property
    def frames(self) -> np.ndarray:
        return np.arange(self.first_frame, self.first_frame + len(self.poses))


def annotate(
    scene: DriveScene, T_velo_map: np.ndarray, vis: Visibility, noise: float, rng: np.random.Generator
) -> list[Annotation]:
    """Tracklets for every agent seen at least once, ordered by first frame (track id = position)."""
    seen = vis.seen()
    out = []
    for i in map(int, np.flatnonzero(seen.any(axis=1))):
        frames = np.flatnonzero(seen[i])
        first, last = int(frames[0]), int(frames[-1])
        span = np.arange(first, last + 1)
        agent = scene.traffic.agents[i]
        true = np.array([_velo_pose(T_velo_map[f] @ scene.T_map_object(i, f)) for f in range(first, last + 1)])
        keyframe = _keyframes(rng, len(span))
        noisy = true + noise * _pose_noise(rng, true, keyframe)
        l, w, h = agent.model.size_lwh
        size = np.array([h, w, l]) * (1.0 + noise * np.clip(rng.normal(0, 0.03, 3), -0.08, 0.08))
        fraction = vis.fraction[i, span]
        occlusion = np.where(
            fraction >= PARTLY_BELOW,
            Occlusion.VISIBLE,
            np.where(fraction >= FULLY_BELOW, Occlusion.PARTLY, Occlusion.FULLY),
        )
        out.append(
            Annotation(
                agent=int(i),
                object_type=agent.model.object_type,
                size_hwl=(float(size[0]), float(size[1]), float(size[2])),
                first_frame=first,
                poses=noisy,
                true_poses=true,
                states=np.where(keyframe, PoseState.LABELED, PoseState.INTERPOLATED),
                occlusion=occlusion,
                keyframe=keyframe,
                truncation=vis.truncation[i, span],
                amt_occlusion=np.round(1.0 - fraction, 3),
                amt_border=np.round(vis.border[i, span], 3),
            )
        )
    return sorted(out, key=lambda a: (a.first_frame, a.agent))


def _velo_pose(T_velo_obj: np.ndarray) -> np.ndarray:
    """(tx, ty, tz, rx, ry, rz): KITTI keeps only the yaw; the origin is the bottom-face centre."""
    R = T_velo_obj[:3, :3]
    return np.array([*T_velo_obj[:3, 3], 0.0, 0.0, np.arctan2(R[1, 0], R[0, 0])])


def _keyframes(rng: np.random.Generator, n: int) -> np.ndarray:
    """First and last frame, and every 1 to 5 frames between, as annotators chose them."""
    key = np.zeros(n, dtype=bool)
    i = 0
    while i < n:
        key[i] = True
        i += int(rng.integers(1, 6))
    key[-1] = True
    return key


def _pose_noise(rng: np.random.Generator, true: np.ndarray, keyframe: np.ndarray) -> np.ndarray:
    """Errors drawn at the keyframes, interpolated between them; shape of ``true``."""
    keys = np.flatnonzero(keyframe)
    xy = true[keys, :2]
    distance = np.maximum(np.linalg.norm(xy, axis=1), 1.0)
    radial = xy / distance[:, None]
    across = np.stack([-radial[:, 1], radial[:, 0]], axis=1)
    along_sigma = 0.02 + 0.0015 * distance  # 0.035 m at 10 m, 0.11 m at 60 m
    err = np.zeros((len(keys), 6))
    err[:, :2] = radial * (along_sigma * rng.normal(size=len(keys)))[:, None] + across * rng.normal(
        0, 0.03, (len(keys), 1)
    )
    err[:, 2] = rng.normal(0, 0.02, len(keys))
    err[:, 5] = rng.normal(0, np.deg2rad(1.5), len(keys))
    frames = np.arange(len(true))
    return np.stack([np.interp(frames, keys, err[:, k]) for k in range(6)], axis=1)


def T_velo_map(scene: DriveScene, T_velo_imu: np.ndarray) -> np.ndarray:
    """(F, 4, 4) map -> Velodyne per frame."""
    return np.stack([T_velo_imu @ invert(T) for T in scene.T_map_imu])


def tracklets_xml(annotations: list[Annotation]) -> str:
    """The boost-serialisation XML of KITTI's tracklet_labels.xml (class ids on each class's first use)."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>',
        "<!DOCTYPE boost_serialization>",
        '<boost_serialization signature="serialization::archive" version="9">',
        '<tracklets class_id="0" tracking_level="0" version="0">',
        f"\t<count>{len(annotations)}</count>",
        "\t<item_version>1</item_version>",
    ]
    for k, a in enumerate(annotations):
        lines.append('\t<item class_id="1" tracking_level="0" version="1">' if k == 0 else "\t<item>")
        h, w, l = a.size_hwl
        lines += [
            f"\t\t<objectType>{a.object_type}</objectType>",
            f"\t\t<h>{h:.7g}</h>",
            f"\t\t<w>{w:.7g}</w>",
            f"\t\t<l>{l:.7g}</l>",
        ]
        lines.append(f"\t\t<first_frame>{a.first_frame}</first_frame>")
        lines.append('\t\t<poses class_id="2" tracking_level="0" version="0">' if k == 0 else "\t\t<poses>")
        lines += [f"\t\t\t<count>{len(a.poses)}</count>", "\t\t\t<item_version>2</item_version>"]
        for j, pose in enumerate(a.poses):
            lines.append(
                '\t\t\t<item class_id="3" tracking_level="0" version="2">' if k == 0 and j == 0 else "\t\t\t<item>"
            )
            for tag, value in zip(("tx", "ty", "tz", "rx", "ry", "rz"), pose, strict=True):
                lines.append(f"\t\t\t\t<{tag}>{_num(value)}</{tag}>")
            kf = int(a.keyframe[j])
            fields = [
                ("state", int(a.states[j])),
                ("occlusion", int(a.occlusion[j])),
                ("occlusion_kf", kf),
                ("truncation", int(a.truncation[j])),
                ("amt_occlusion", _num(a.amt_occlusion[j])),
                ("amt_occlusion_kf", kf),
                ("amt_border_l", _num(a.amt_border[j, 0])),
                ("amt_border_r", _num(a.amt_border[j, 1])),
                ("amt_border_kf", -1),
            ]
            lines += [f"\t\t\t\t<{tag}>{value}</{tag}>" for tag, value in fields]
            lines.append("\t\t\t</item>")
        lines += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    lines += ["</tracklets>", "</boost_serialization>", ""]
    return "\n".join(lines)


def _num(value: float) -> str:
    """Full precision, and ``0`` rather than ``0.0`` as KITTI prints it."""
    v = float(value)
    return "0" if v == 0 else repr(v)


def write_tracklets(path: Path, annotations: list[Annotation]) -> None:
    Path(path).write_text(tracklets_xml(annotations))
