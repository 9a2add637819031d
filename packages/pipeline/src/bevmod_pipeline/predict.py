"""`predict`: a checkpoint run causally over KITTI raw drives or a labels MCAP, with or without ground truth.

For every frame with a predecessor: flow from the previous frame (the backend
and parameters of the flow cache the checkpoint trained on, when that cache is
still there; bevmod_flow's default otherwise), the network, BEV probabilities
(a front-view head is projected by IPM), then the moving objects
(`bevmod_pipeline.objects`). Writes ``predictions.mcap`` (Foxglove grids and
images on the frames' camera timestamps; the ground truth beside them when the
input is a labels MCAP) and ``objects.jsonl`` (one line per frame).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, InputError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.geometry import invert
from bevmod_core.kitti import KittiDrive, find_drives, scale_projection
from bevmod_core.kitti.drive import DRIVE_DIR
from bevmod_core.labels import BevLabels, LabelsReader
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, sha256_file
from bevmod_eval.predictions import PredictionsWriter
from bevmod_flow import FlowConfig, compute_flow
from bevmod_model import Checkpoint, load_checkpoint
from bevmod_model.inputs import flow_tensor, rgb_tensor
from bevmod_model.ipm import warp_to_bev
from bevmod_pipeline.objects import ObjectTracker, extract_objects
from bevmod_train import TrainConfig
from bevmod_train.data import chosen_layers, class_ids
from bevmod_train.transforms import GridResampler


@dataclass(frozen=True)
class Frame:
    drive: str
    frame: int
    timestamp_ns: int
    image: np.ndarray  # RGB uint8
    P: np.ndarray  # 3x4, camera-2 points to pixels of ``image``
    T_world_camera: np.ndarray | None  # camera 2 in the drive's world frame, where the input has ego poses
    truth: BevLabels | None = None  # the labels' BEV layers, where the input has labels


@dataclass
class PredictSummary:
    out_dir: Path
    drives: int
    frames: int  # frames predicted
    skipped: int  # frames without a predecessor (no motion input)
    objects: int  # moving-object detections over all frames
    seconds: float
    device: str

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


def predict(
    checkpoint_path: str | Path,
    source: str | Path,
    out_dir: str | Path,
    *,
    drives: str = "*",
    threshold: float = 0.5,
    device: str = "auto",
    progress: Progress | None = None,
) -> PredictSummary:
    """Predict every frame of ``source`` (a KITTI raw root or drive folder, or a labels MCAP) into ``out_dir``."""
    if not 0 < threshold < 1:
        raise ConfigError(f"threshold must be in (0, 1), got {threshold}")
    progress, source, out_dir = progress or NullProgress(), Path(source), Path(out_dir)
    if not source.exists():
        raise InputError("does not exist (expected a KITTI raw root or drive folder, or a labels MCAP)", source)
    torch_device = torch.device(
        "cuda" if device == "auto" and torch.cuda.is_available() else "cpu" if device == "auto" else device
    )
    checkpoint = load_checkpoint(checkpoint_path)
    net = checkpoint.model.to(torch_device).eval()
    flow_config = _flow_config(checkpoint, progress)
    config = checkpoint.config
    provenance = make_provenance(
        "predict",
        {"threshold": threshold, "flow": flow_config.__dict__ if flow_config else None, "model": config.to_dict()},
        {"checkpoint": sha256_file(Path(checkpoint_path)), "source": str(source)},
    )
    truth_layers = _truth_layers(source, checkpoint)
    out_dir.mkdir(parents=True, exist_ok=True)
    counts = {"drives": 0, "frames": 0, "skipped": 0, "objects": 0}
    started = time.perf_counter()
    with (
        atomic_path(out_dir / "predictions.mcap") as mcap_tmp,
        atomic_path(out_dir / "objects.jsonl") as objects_tmp,
        PredictionsWriter(mcap_tmp, config.grid, provenance) as writer,
        open(objects_tmp, "w") as objects_file,
    ):
        for drive, frames, total in _drives(source, drives):
            counts["drives"] += 1
            progress.start(drive, drive, total)
            tracker, previous = ObjectTracker(), None
            for frame in frames:
                progress.advance(drive)
                if config.motion != "none" and (previous is None or previous.frame != frame.frame - 1):
                    previous, counts["skipped"] = frame, counts["skipped"] + 1
                    continue
                prob, front = _probabilities(net, checkpoint, frame, previous, flow_config, torch_device)
                previous = frame
                detections = tracker.update(extract_objects(prob[0], config.grid, threshold), frame.timestamp_ns,
                                            frame.T_world_camera)  # fmt: skip
                writer.add_frame("prediction", frame.drive, frame.frame, frame.timestamp_ns, prob[0], prob[1],
                                 threshold, front)  # fmt: skip
                if frame.truth is not None:
                    writer.add_labels(frame.drive, frame.frame, frame.timestamp_ns, *truth_layers(frame.truth))
                record = {
                    "drive": frame.drive,
                    "frame": frame.frame,
                    "timestamp_ns": frame.timestamp_ns,
                    "velocity_frame": "camera_02, ego motion removed" if frame.T_world_camera is not None
                    else "camera_02, relative to the moving camera",
                    "objects": [d.to_dict() for d in detections],
                }  # fmt: skip
                objects_file.write(json.dumps(record) + "\n")
                counts["frames"] += 1
                counts["objects"] += len(detections)
    if counts["frames"] == 0:
        raise InputError("no frame could be predicted (each needs an image and, with motion input, its predecessor)",
                         source)  # fmt: skip
    return PredictSummary(out_dir, seconds=time.perf_counter() - started, device=str(torch_device), **counts)


def _flow_config(checkpoint: Checkpoint, progress: Progress) -> FlowConfig | None:
    """The flow the network was trained on: the settings of its flow cache if that file is still there."""
    if checkpoint.config.motion != "flow":
        return None
    path = checkpoint.extra.get("inputs", {}).get("flow", {}).get("path")
    if path and Path(path).is_file():
        with FlowCacheReader(Path(path)) as cache:
            cached = cache.config
        params = dict(cached["params"])  # a backend's params name its preset beside the values that decide the field
        return FlowConfig(backend=cached["backend"], preset=params.pop("preset", None), params=params,
                          scale=cached["scale"])  # fmt: skip
    why = f"the flow cache it trained on ({path}) is gone" if path else "the checkpoint names no flow cache"
    progress.log(f"{why}: flow with bevmod_flow's default settings")
    return FlowConfig()


def _truth_layers(source: Path, checkpoint: Checkpoint) -> Callable[[BevLabels], tuple[np.ndarray, np.ndarray]]:
    """Labels drawn like the predictions: the classes the checkpoint trained on, on its grid."""
    if source.suffix.lower() != ".mcap":
        return lambda bev: (bev.moving, bev.static)  # never called: raw drives carry no BEV labels
    with LabelsReader(source) as labels:
        resample = GridResampler(labels.grid, checkpoint.config.grid)
    trained = checkpoint.extra.get("train_config")
    ids = class_ids(TrainConfig.from_dict(trained)) if trained else None

    def layers(bev: BevLabels) -> tuple[np.ndarray, np.ndarray]:
        moving, static = chosen_layers(bev, ids)
        return resample(moving), resample(static)

    return layers


@torch.inference_mode()
def _probabilities(
    net: torch.nn.Module, checkpoint: Checkpoint, frame: Frame, previous: Frame | None,
    flow_config: FlowConfig | None, device: torch.device,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:  # fmt: skip
    """BEV probabilities (2, rows, cols) of one frame, and the image-plane ones of a front-view head."""
    config = checkpoint.config
    height, width = frame.image.shape[:2]
    P = torch.from_numpy(scale_projection(frame.P, (width, height), config.input_size).astype(np.float32))[None]
    rgb = rgb_tensor(frame.image, config.input_size)[None]
    motion = None
    if config.motion == "flow" and previous is not None and flow_config is not None:
        motion = flow_tensor(compute_flow(previous.image, frame.image, flow_config), config.input_size)[None]
    elif config.motion == "rgb_prev" and previous is not None:
        motion = rgb_tensor(previous.image, config.input_size)[None]
    prob = torch.sigmoid(net(rgb.to(device), None if motion is None else motion.to(device), P.to(device)).float())
    if config.head == "bev":
        return prob[0].cpu().numpy(), None
    bev = warp_to_bev(prob, P.to(device), config.grid, config.camera_height, config.pitch)
    front = prob[0].cpu().numpy()
    return bev[0].cpu().numpy(), (front[0], front[1])


def _drives(source: Path, pattern: str) -> Iterator[tuple[str, Iterator[Frame], int]]:
    """(drive name, its frames with images in order, how many) for each drive of the source."""
    if source.suffix.lower() == ".mcap":
        yield from _labels_drives(source, pattern)
        return
    kitti_drives = [KittiDrive.from_path(source)] if DRIVE_DIR.match(source.name) else find_drives(source, pattern)
    for drive in kitti_drives:
        frames = drive.image_frames(2)
        if frames:
            yield drive.name, _kitti_frames(drive, frames), len(frames)


def _kitti_frames(drive: KittiDrive, frames: list[int]) -> Iterator[Frame]:
    stamps, calib = drive.frame_timestamps_ns(), drive.calibration
    size = drive.image_size(2)
    P = calib.P_cam2(size)
    T_imu_cam2 = invert(calib.T_cam2_imu)
    for index in frames:
        yield Frame(drive.name, index, int(stamps[index]), drive.image(index), P, drive.T_world_imu[index] @ T_imu_cam2)


def _labels_drives(path: Path, pattern: str) -> Iterator[tuple[str, Iterator[Frame], int]]:
    import fnmatch

    with LabelsReader(path) as labels:
        for drive in labels.drives:
            if not fnmatch.fnmatch(drive, pattern):
                continue
            keys = [k for k in labels.frames if k.drive == drive and k.has_image]
            if keys:
                yield drive, _labels_frames(labels, drive, keys), len(keys)


def _labels_frames(labels: LabelsReader, drive: str, keys: list[Any]) -> Iterator[Frame]:
    P = labels.camera(drive).P
    for key in keys:
        bev = labels.bev(drive, key.frame)
        yield Frame(drive, key.frame, key.timestamp_ns, labels.image(drive, key.frame), P,
                    labels.T_world_camera(drive, key.frame), bev)  # fmt: skip
