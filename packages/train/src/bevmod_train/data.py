"""Training samples from the labels MCAP and the flow cache: which frames, which split, and one sample's tensors.

A sample is a frame with an image, a predecessor with an image, and a cached
flow field (the flow from the predecessor to it). Splits are by drive, never
by frame. Targets are the model's two output channels (moving, static) of the
chosen classes, on the model's BEV grid (head "bev") or in the image plane at
the input size (head "front").
"""

from __future__ import annotations

import fnmatch
import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from bevmod_core.errors import ConfigError, InputError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import GridResampler
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.kitti.calib import scale_projection
from bevmod_core.labels import FRONT_VIEW_MOVING, FRONT_VIEW_STATIC, CameraInfo, LabelsReader
from bevmod_core.samples import Sample
from bevmod_model.inputs import network_inputs
from bevmod_train.config import TrainConfig
from bevmod_train.transforms import (
    flip_about_principal_point,
    flip_flow,
    flipped_projection,
    jitter,
    photometric_factors,
)


def split_drives(drives: list[str], config: TrainConfig) -> tuple[list[str], list[str]]:
    """(training drives, validation drives) from the configuration; refuses an empty side or a drive in both."""
    if config.split_file:
        path = Path(config.split_file)
        try:
            split = json.loads(path.read_text())
            train_patterns, val_patterns = list(split["train"]), list(split["val"])
        except FileNotFoundError:
            raise InputError("split file does not exist", path) from None
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise InputError(
                f"not a split file ({type(exc).__name__}: {exc})",
                path,
                hint='expected JSON {"train": [drive or glob, ...], "val": [...]}',
            ) from None
        train, val = _matching(drives, train_patterns, "train"), _matching(drives, val_patterns, "val")
        both = sorted(set(train) & set(val))
        if both:
            raise ConfigError(f"drives in both the training and the validation split: {', '.join(both)}", path)
    elif config.val_drives:
        val = _matching(drives, list(config.val_drives), "validation")
        train = [d for d in drives if d not in val]
    else:
        val, train = drives[-1:], drives[:-1]
    for name, side in (("training", train), ("validation", val)):
        if not side:
            raise ConfigError(
                f"the {name} split is empty (drives with samples: {', '.join(drives) or 'none'})",
                hint="splits are by drive: hold out some drives with --val-drives GLOB or a split file",
            )
    return train, val


def _matching(drives: list[str], patterns: list[str], side: str) -> list[str]:
    for pattern in patterns:
        if not fnmatch.filter(drives, pattern):
            raise ConfigError(f"{side} drive pattern {pattern!r} matches no drive with samples ({', '.join(drives)})")
    return [d for d in drives if any(fnmatch.fnmatchcase(d, p) for p in patterns)]


def target_classes(config: TrainConfig) -> tuple[str, ...] | None:
    """The class names whose cells are targets; None for every labelled class."""
    return None if config.classes == "all" else tuple(VEHICLE_CLASSES)


def check_front_view_classes(labels: LabelsReader, config: TrainConfig) -> None:
    """The front-view label map has no class layer: a front head can only train on every labelled class."""
    labelled = labels.dataset.get("label_config", {}).get("classes", [])
    if config.model.head == "front" and config.classes == "vehicles" and not set(labelled) <= set(VEHICLE_CLASSES):
        raise ConfigError(
            f"the front-view labels mark every labelled class ({', '.join(labelled)}), not vehicles only",
            labels.path,
            hint="train the front head with --classes all, or label with vehicle classes only",
        )


class FrameDataset(Dataset):
    """One sample's tensors: rgb, motion (absent for motion "none"), P at the input size, target (2, rows, cols).

    Indexed by a sample number (no augmentation) or, for training, by
    ``(epoch, number)`` from `EpochSampler`: the augmentation of a sample is then
    drawn from a generator seeded with (seed, epoch, number), the same in any
    worker, with any number of workers, and after a resume.
    Readers are opened lazily in each process that reads (data-loader workers).
    """

    def __init__(
        self, labels: LabelsReader, flow: FlowCacheReader, samples: list[Sample], config: TrainConfig, augment: bool
    ):
        self.labels_path, self.flow_path = labels.path, flow.path
        self.samples, self.config, self.augment = samples, config, augment
        self.cameras: dict[str, CameraInfo] = {d: labels.camera(d) for d in {s.drive for s in samples}}
        self.field_sizes = {d: flow.field_size(d) for d in self.cameras}
        self.classes = target_classes(config)
        self.resample = GridResampler(labels.grid, config.model.grid) if config.model.head == "bev" else None
        self._readers: tuple[int, LabelsReader, FlowCacheReader] | None = None

    def __len__(self) -> int:
        return len(self.samples)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_readers": None}  # each process opens its own

    def readers(self) -> tuple[LabelsReader, FlowCacheReader]:
        if self._readers is None or self._readers[0] != os.getpid():
            self._readers = (os.getpid(), LabelsReader(self.labels_path), FlowCacheReader(self.flow_path))
        return self._readers[1], self._readers[2]

    def target(self, number: int) -> np.ndarray:
        """bool (2, rows, cols): moving and static cells of the chosen classes, before augmentation."""
        labels, _ = self.readers()
        sample = self.samples[number]
        if self.resample is None:
            front = labels.front_view(sample.drive, sample.frame)
            return np.stack([front == FRONT_VIEW_MOVING, front == FRONT_VIEW_STATIC])
        moving, static = labels.bev(sample.drive, sample.frame).of_classes(self.classes)
        return np.stack([self.resample(moving), self.resample(static)])

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, number = key if isinstance(key, tuple) else (0, key)
        labels, flow = self.readers()
        sample, model = self.samples[number], self.config.model
        camera = self.cameras[sample.drive]
        image = labels.image(sample.drive, sample.frame)
        previous = labels.image(sample.drive, sample.frame - 1) if model.motion == "rgb_prev" else None
        field = flow.flow(sample.drive, sample.frame) if model.motion == "flow" else None
        target = self.target(number)
        P = camera.P

        rng = np.random.default_rng([self.config.seed, epoch, number]) if self.augment else None
        if rng is not None and rng.random() < self.config.flip_probability:
            cx = P[0, 2] / P[2, 2]
            image = flip_about_principal_point(image, cx)
            previous = None if previous is None else flip_about_principal_point(previous, cx)
            if field is not None:
                cx_field = scale_projection(P, (camera.width, camera.height), self.field_sizes[sample.drive])[0, 2]
                field = flip_flow(field, cx_field)
            if self.resample is None:
                target = np.stack([flip_about_principal_point(t.view(np.uint8), cx, nearest=True) > 0 for t in target])
            else:
                target = target[:, :, ::-1]  # the grid is symmetric about x = 0
            P = flipped_projection(P)
        item = network_inputs(model, image, P, previous, field)
        item["target"] = torch.from_numpy(self._at_output_size(target))
        if rng is not None and self.config.jitter > 0:  # at the input size: cheaper than on the full frame
            factors = photometric_factors(rng, self.config.jitter)
            item["rgb"] = jitter(item["rgb"], factors)
            if previous is not None:
                item["motion"] = jitter(item["motion"], factors)
        return item

    def _at_output_size(self, target: np.ndarray) -> np.ndarray:
        """float32 (2, rows, cols); a front-view target is resized to the input size by majority of area."""
        if self.resample is not None:
            return np.ascontiguousarray(target, dtype=np.float32)
        width, height = self.config.model.input_size
        resized = [
            cv2.resize(t.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA) >= 0.5 for t in target
        ]
        return np.stack(resized).astype(np.float32)


def positive_fractions(dataset: FrameDataset) -> tuple[float, float]:
    """Fraction of (moving, static) target cells over the dataset, before augmentation."""
    positives = np.zeros(2)
    cells = 0
    for number in range(len(dataset)):
        target = dataset._at_output_size(dataset.target(number))
        positives += target.sum(axis=(1, 2))
        cells += target[0].size
    return float(positives[0] / cells), float(positives[1] / cells)
