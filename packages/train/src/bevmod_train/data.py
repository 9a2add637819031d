"""Training samples from the labels MCAP and the flow cache: which frames, which split, and each sample's tensors.

A sample is a frame with an image, a predecessor with an image, and a cached
flow field (`bevmod_core.samples`). Splits are by drive, never by frame.
Targets are the model's two output channels (moving, static) of the chosen
classes, on the model's BEV grid (head "bev") or in the image plane at the
input size (head "front"); where the labels hold LiDAR depth, the depth of
each input pixel's nearest return (0 where there is none) is a target too.

Every sample is made once, at the model's input size, by the model package's
input contract (`bevmod_model.inputs.network_inputs`), and kept in memory
(`PreparedSamples`): decoding PNGs and resizing flow every epoch would cost
the training loop about half its speed on a CPU. The augmentation
(`bevmod_train.transforms`) works on those small tensors.
"""

from __future__ import annotations

import fnmatch
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from bevmod_core.errors import BevmodError, ConfigError, InputError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import GridResampler
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.labels import FRONT_VIEW_MOVING, FRONT_VIEW_STATIC, CameraInfo, LabelsReader, class_layer_value
from bevmod_core.progress import Progress
from bevmod_core.samples import Sample, SampleReaders
from bevmod_core.workers import user_error_from_worker
from bevmod_model.inputs import network_inputs
from bevmod_train.config import TrainConfig
from bevmod_train.transforms import flipped, jitter, photometric_factors, zoomed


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


@dataclass
class PreparedSamples:
    """Every sample's network inputs and targets at the model's sizes, made once, in memory (float16 where float)."""

    samples: list[Sample]
    rgb: torch.Tensor  # (N, 3, H, W) normalised as network_inputs makes it
    motion: torch.Tensor | None  # (N, 2|3|4, H, W): flow, the previous frame or ego-motion fields; None for "none"
    P: torch.Tensor  # (N, 3, 4) float32, projecting into the input
    target: torch.Tensor  # (N, 2, rows, cols) bool: moving, static
    depth: torch.Tensor  # (N, H, W) LiDAR depth per input pixel (camera z, m), 0 where no return
    cell_weight: torch.Tensor | None = None  # (N, rows, cols) the BCE multiplier of config.class_weights per cell

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def frames_with_depth(self) -> int:
        return int((self.depth.flatten(1) > 0).any(dim=1).sum())

    def positive_fractions(self) -> tuple[float, float]:
        """Fraction of (moving, static) target cells, before augmentation."""
        fractions = self.target.float().mean(dim=(0, 2, 3))
        return float(fractions[0]), float(fractions[1])


class _RawSamples(Dataset):
    """One sample read from the labels and the flow cache and made into the network's inputs (for `prepare`)."""

    def __init__(self, labels: LabelsReader, flow: FlowCacheReader, samples: list[Sample], config: TrainConfig):
        self.readers = SampleReaders(labels.path, flow.path)
        self.samples, self.model = samples, config.model
        self.cameras: dict[str, CameraInfo] = {d: labels.camera(d) for d in {s.drive for s in samples}}
        self.classes = target_classes(config)
        self.resample = GridResampler(labels.grid, config.model.grid) if config.model.head == "bev" else None
        self.class_weights = config.class_weights

    def cell_weight(self, class_id: np.ndarray) -> np.ndarray:
        """The BCE multiplier per model cell: a class's weight where most of the cell is that class's, else 1."""
        assert self.resample is not None  # class weights are for head "bev" (TrainConfig checks)
        weight = np.ones(self.model.grid.shape, np.float32)
        for name, value in self.class_weights:
            weight[self.resample(class_id == class_layer_value(name))] = value
        return weight

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, number: int) -> dict[str, torch.Tensor]:
        labels, flow = self.readers()
        s, model = self.samples[number], self.model
        image = labels.image(s.drive, s.frame)
        previous = labels.image(s.drive, s.frame - 1) if model.motion == "rgb_prev" else None
        field = flow.flow(s.drive, s.frame) if model.motion == "flow" else None
        ego = labels.camera_motion(s.drive, s.frame) if model.ego_motion else None
        item = network_inputs(model, image, self.cameras[s.drive].P, previous, field, ego)
        size = model.input_size
        if self.resample is None:
            front = labels.front_view(s.drive, s.frame)
            target = [resize_mask(front == FRONT_VIEW_MOVING, size), resize_mask(front == FRONT_VIEW_STATIC, size)]
        else:
            bev = labels.bev(s.drive, s.frame)
            moving, static = bev.of_classes(self.classes)
            target = [self.resample(moving), self.resample(static)]
            if self.class_weights:
                item["cell_weight"] = torch.from_numpy(self.cell_weight(bev.class_id))
        item["target"] = torch.from_numpy(np.stack(target))
        depth = labels.depth(s.drive, s.frame) if labels.has_depth(s.drive, s.frame) else None
        item["depth"] = torch.from_numpy(
            np.zeros(size[::-1], np.float32) if depth is None else sparse_at_size(depth, size)
        )
        return {k: v.half() if v.is_floating_point() and k != "P" else v for k, v in item.items()}


def resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A boolean image-plane mask at ``size`` (width, height), by majority of area."""
    return cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5


def sparse_at_size(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A sparse depth map (H, W), 0 = none, at ``size`` (width, height): the nearest return within each new pixel."""
    height, width = depth.shape
    rows, cols = np.nonzero(depth)
    out_w, out_h = size
    # The new pixel that covers each return's pixel centre (pixel centres aligned, as scale_projection's P).
    u = np.minimum(((cols + 0.5) * out_w / width).astype(np.int64), out_w - 1)
    v = np.minimum(((rows + 0.5) * out_h / height).astype(np.int64), out_h - 1)
    nearest = np.full((out_h, out_w), np.inf, np.float32)
    np.minimum.at(nearest, (v, u), depth[rows, cols])
    nearest[np.isinf(nearest)] = 0.0
    return nearest


def prepare(
    labels: LabelsReader,
    flow: FlowCacheReader,
    samples: list[Sample],
    config: TrainConfig,
    progress: Progress,
    what: str,
) -> PreparedSamples:
    """Read and make every sample once, in ``config.workers`` processes; a progress bar over the samples."""
    raw = _RawSamples(labels, flow, samples, config)
    loader = DataLoader(raw, batch_size=16, num_workers=config.workers, collate_fn=_stack)
    progress.start(f"prepare {what}", f"preparing {what} samples", len(samples))
    parts: dict[str, list[torch.Tensor]] = {}
    try:
        for batch in loader:
            for key, value in batch.items():
                parts.setdefault(key, []).append(value)
            progress.advance(f"prepare {what}", len(batch["rgb"]))
    except BevmodError as exc:  # a damaged frame found by a worker: the worker's own line
        raise user_error_from_worker(exc) from None
    tensors = {key: torch.cat(values) for key, values in parts.items()}
    return PreparedSamples(
        samples=samples,
        rgb=tensors["rgb"],
        motion=tensors.get("motion"),
        P=tensors["P"],
        target=tensors["target"],
        depth=tensors["depth"],
        cell_weight=tensors.get("cell_weight"),
    )


def _stack(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {key: torch.stack([item[key] for item in items]) for key in items[0]}


class FrameDataset(Dataset):
    """One sample's tensors from `PreparedSamples`: rgb, motion, P, target, depth; augmented for training.

    Indexed by a sample number (no augmentation) or, for training, by
    ``(epoch, number)`` from `EpochSampler`: the augmentation of a sample is then
    drawn from a generator seeded with (seed, epoch, number), the same in any
    worker, with any number of workers, and after a resume.
    """

    def __init__(self, prepared: PreparedSamples, config: TrainConfig, augment: bool):
        self.prepared, self.config, self.augment = prepared, config, augment

    def __len__(self) -> int:
        return len(self.prepared)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, number = key if isinstance(key, tuple) else (0, key)
        p, model = self.prepared, self.config.model
        item = {
            "rgb": p.rgb[number].float(),
            "P": p.P[number],
            "target": p.target[number],
            "depth": p.depth[number].float(),
        }
        if p.motion is not None:
            item["motion"] = p.motion[number].float()
        if p.cell_weight is not None:
            item["cell_weight"] = p.cell_weight[number].float()
        rng = np.random.default_rng([self.config.seed, epoch, number]) if self.augment else None
        if rng is not None and rng.random() < self.config.flip_probability:
            item = flipped(item, model.head == "bev", model.motion)
        if rng is not None and self.config.zoom > 0:
            item = zoomed(item, float(rng.uniform(1 - self.config.zoom, 1 + self.config.zoom)), model.head == "bev",
                          model.motion)  # fmt: skip
        if rng is not None and self.config.jitter > 0:
            factors = photometric_factors(rng, self.config.jitter)
            item["rgb"] = jitter(item["rgb"], factors)
            if model.motion == "rgb_prev":
                item["motion"] = jitter(item["motion"], factors)
        item["target"] = item["target"].float()
        return item
