"""`predict`: a checkpoint run causally over KITTI raw drives or a labels MCAP, with or without ground truth.

For every frame with a predecessor: `bevmod_model.Predictor` (flow from the
previous frame with the settings the checkpoint learned from, as its training
record names them; the network; BEV probabilities, a front-view head projected
by IPM; decisions at the checkpoint's threshold), then the moving objects
(`bevmod_pipeline.objects`). Writes ``predictions.mcap`` (Foxglove grids and
images on the frames' camera timestamps; the ground truth beside them when the
input is a labels MCAP) and ``objects.jsonl`` (one line per frame).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bevmod_core.atomic import atomic_path, exclusive_lock, writable_folder
from bevmod_core.errors import ConfigError, InputError
from bevmod_core.geometry import camera_motion, invert
from bevmod_core.grid import GridResampler
from bevmod_core.kitti import KittiDrive, find_drives
from bevmod_core.kitti.drive import DRIVE_DIR, matches
from bevmod_core.labels import BevLabels, LabelsReader
from bevmod_core.predictions import PredictionsWriter
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, sha256_file
from bevmod_flow import FlowConfig
from bevmod_model import Checkpoint, Predictor, load_checkpoint
from bevmod_pipeline.objects import ObjectTracker, extract_objects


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
    runtime: str = ""  # the runtime and precision that ran, and why (bevmod_model.runtimes.RuntimeChoice)

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


def predict(
    checkpoint_path: str | Path,
    source: str | Path,
    out_dir: str | Path,
    *,
    drives: str | Sequence[str] = "*",
    threshold: float | None = None,
    device: str = "auto",
    precision: str = "auto",
    runtime: str = "auto",
    exported: str | Path | None = None,
    flip_average: bool | None = None,
    flow_weights: str | Path | None = None,
    progress: Progress | None = None,
) -> PredictSummary:
    """Predict every frame of ``source`` (a KITTI raw root or drive folder, or a labels MCAP) into ``out_dir``.

    ``threshold`` None decides at the checkpoint's own threshold (chosen on its validation drives).
    ``runtime`` "onnxruntime" or "openvino" runs the network exported to ONNX: ``exported``, a file `bevmod export`
    made from this checkpoint, or the export cache's when None (`bevmod_model.runtimes`); "auto" the fastest runtime
    that keeps the decisions (`bevmod_model.runtimes.choose_runtime`). ``flip_average`` True
    also runs each frame's mirror image and averages the two outputs (`bevmod_model.mirror`), False does not;
    None does what the checkpoint chose on its validation drives. ``flow_weights``: a learned flow's weights file
    where it is not where the training flow cache recorded it (its SHA-256 must be the one recorded).
    """
    if threshold is not None and not 0 < threshold < 1:
        raise ConfigError(f"threshold must be in (0, 1), got {threshold}")
    progress, source, out_dir = progress or NullProgress(), Path(source), Path(out_dir)
    if not source.exists():
        raise InputError("does not exist (expected a KITTI raw root or drive folder, or a labels MCAP)", source)
    checkpoint = load_checkpoint(checkpoint_path)
    flow_config = _flow_config(checkpoint, progress, flow_weights, device)
    predictor = Predictor(checkpoint, device, precision, flow_config.make_function() if flow_config else None,
                          threshold, runtime=runtime, exported=exported, flip_average=flip_average)  # fmt: skip
    config = checkpoint.config
    provenance = make_provenance(
        "predict",
        {"threshold": predictor.threshold, "precision": predictor.precision, "runtime": predictor.runtime,
         "flip_average": predictor.flip_average, "flow": dataclasses.asdict(flow_config) if flow_config else None,
         "model": config.to_dict()},
        {"checkpoint": sha256_file(Path(checkpoint_path)), "source": str(source)},
    )  # fmt: skip
    truth_layers = _truth_layers(source, checkpoint)
    writable_folder(out_dir)
    counts = {"drives": 0, "frames": 0, "skipped": 0, "objects": 0}
    # Both files are on one disk: a full one is reported with the space the whole output needs.
    frames_total = sum(total for _, _, total in _drives(source, drives))
    needed = frames_total * _bytes_per_frame(config.grid.rows * config.grid.cols)
    started = time.perf_counter()
    with (
        exclusive_lock(out_dir / ".lock", "predict", out_dir),
        atomic_path(out_dir / "predictions.mcap", needed) as mcap_tmp,
        atomic_path(out_dir / "objects.jsonl", needed) as objects_tmp,
        PredictionsWriter(mcap_tmp, config.grid, provenance) as writer,
        open(objects_tmp, "w") as objects_file,
    ):
        for name in ("predictions.mcap", "objects.jsonl"):  # an earlier pair goes: never one file of each run
            (out_dir / name).unlink(missing_ok=True)
        for drive, frames, total in _drives(source, drives):
            counts["drives"] += 1
            progress.start(drive, drive, total)
            tracker, previous = ObjectTracker(), None
            for frame in frames:
                progress.advance(drive)
                if predictor.needs_previous and (previous is None or previous.frame != frame.frame - 1):
                    previous, counts["skipped"] = frame, counts["skipped"] + 1
                    continue
                ego = _camera_motion(previous, frame, source) if predictor.config.ego_motion else None
                prediction = predictor(frame.image, frame.P, None if previous is None else previous.image, None, ego)
                previous = frame
                bev = prediction.bev
                detections = tracker.update(extract_objects(bev[0], config.grid, predictor.threshold),
                                            frame.timestamp_ns, frame.T_world_camera)  # fmt: skip
                front = None if prediction.front is None else (prediction.front[0], prediction.front[1])
                writer.add_frame("prediction", frame.drive, frame.frame, frame.timestamp_ns, bev[0], bev[1],
                                 predictor.threshold, front)  # fmt: skip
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
        if counts["frames"] == 0:  # inside the block: the empty files are not renamed into place
            raise InputError("no frame could be predicted (each needs an image and, with motion input, its "
                             "predecessor)", source)  # fmt: skip
    return PredictSummary(out_dir, seconds=time.perf_counter() - started, device=str(predictor.device),
                          runtime=str(predictor.runtime_choice), **counts)  # fmt: skip


def _camera_motion(previous: Frame | None, frame: Frame, source: Path) -> np.ndarray:
    """The camera's motion from ``previous`` to ``frame``, which a network with ego-motion inputs takes."""
    if previous is None or previous.T_world_camera is None or frame.T_world_camera is None:
        raise InputError(f"{frame.drive} frame {frame.frame} has no camera poses (OXTS or /tf)", source,
                         hint="the checkpoint's network takes ego-motion inputs, made from the poses")  # fmt: skip
    return camera_motion(previous.T_world_camera, frame.T_world_camera)


def _bytes_per_frame(cells: int) -> int:
    """About what one frame adds to predictions.mcap and objects.jsonl, for a full disk's error line.

    1.25 bytes per BEV cell was measured on an untrained model's noisy
    probabilities with the labels' image beside them (a trained model's
    compress better), and some 400 bytes for the frame's line of objects.
    """
    return int(1.25 * cells) + 400


def _flow_config(
    checkpoint: Checkpoint, progress: Progress, weights: str | Path | None = None, device: str = "auto"
) -> FlowConfig | None:
    """The flow the network was trained on, as its training record names it; bevmod_flow's default if unknown."""
    if checkpoint.config.motion != "flow":
        return None
    if checkpoint.record.flow_settings is not None:
        return FlowConfig.of_cache(checkpoint.record.flow_settings, weights=weights, device=device)
    progress.log("the checkpoint does not say which flow it trained on: flow with bevmod_flow's default settings")
    return FlowConfig()


def _truth_layers(source: Path, checkpoint: Checkpoint) -> Callable[[BevLabels], tuple[np.ndarray, np.ndarray]]:
    """Labels drawn like the predictions: the classes the checkpoint trained on, on its grid."""
    if source.suffix.lower() != ".mcap":
        return lambda bev: (bev.moving, bev.static)  # never called: raw drives carry no BEV labels
    with LabelsReader(source) as labels:
        resample = GridResampler(labels.grid, checkpoint.config.grid)
    classes = checkpoint.record.classes

    def layers(bev: BevLabels) -> tuple[np.ndarray, np.ndarray]:
        moving, static = bev.of_classes(classes)
        return resample(moving), resample(static)

    return layers


def _drives(source: Path, pattern: str | Sequence[str]) -> Iterator[tuple[str, Iterator[Frame], int]]:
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


def _labels_drives(path: Path, pattern: str | Sequence[str]) -> Iterator[tuple[str, Iterator[Frame], int]]:
    with LabelsReader(path) as labels:
        for drive in labels.drives:
            if not matches(drive, [pattern] if isinstance(pattern, str) else pattern):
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
