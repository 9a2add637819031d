"""`TrainConfig`: everything that decides a training run, frozen, stored in the run and in its checkpoints.

Two presets (`preset`):

- ``paper``: the paper's "Experimental Setup" — ResNet18 encoders at
  torchvision's width, the model package's default input (832x256) and the
  labels' default grid (0.25 m cells, 0-50 m forward, ±25 m lateral), batch 16,
  Ranger, weighted BCE, 60 epochs.
- ``tiny``: a run of minutes on 2 CPU cores, for the demo and the tests —
  320x96 input, 0.5 m cells, encoders at a quarter of ResNet18's width and a
  quarter-width decoder, batch 4, 12 epochs, lr 5e-3 (chosen on synthetic
  drives: docs/experiments.md).

A variant (`VARIANTS`) picks the model's motion input, head and view transform
on top of a preset; variant ``depth`` (`RECOMMENDED`, the default of `preset`
and of ``bevmod train``) is the lift view transform trained with LiDAR depth
supervision on the RGB + flow streams. The paper's three configurations are
``flow``, ``rgb_prev`` and ``front``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from typing import Any

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_core.kitti import OBJECT_TYPES
from bevmod_model import ModelConfig
from bevmod_model.runtime import DEVICES, PRECISIONS
from bevmod_train.loss import ENET_C

# name -> (motion input, head, view transform) of the model package's ModelConfig
VARIANTS: dict[str, dict[str, Any]] = {
    "flow": {"motion": "flow", "head": "bev", "view_transform": "learned"},  # the paper's RGB + flow, end to end
    "rgb_prev": {"motion": "rgb_prev", "head": "bev", "view_transform": "learned"},  # the paper's RGB + RGB(prev)
    "rgb": {"motion": "none", "head": "bev", "view_transform": "learned"},  # no motion input: an ablation
    "front": {"motion": "flow", "head": "front", "view_transform": "none"},  # front view, projected by IPM in eval
    "ipm": {"motion": "flow", "head": "bev", "view_transform": "ipm"},  # feature maps projected by flat-ground IPM
    "lift": {"motion": "flow", "head": "bev", "view_transform": "lift"},  # lift-splat, depth learned unsupervised
    "depth": {"motion": "flow", "head": "bev", "view_transform": "lift"},  # lift-splat, LiDAR-supervised depth
}
DEPTH_SUPERVISED = ("depth",)  # variants whose depth head trains against projected LiDAR returns
LIFTED = ("lift", "depth")  # variants whose view transform is the lift-splat
RECOMMENDED = "depth"
CLASS_SETS = ("vehicles", "all")
OPTIMIZERS = ("ranger", "adamw")
SCHEDULES = ("flat_cos", "cosine", "constant")
FLIP_AVERAGE = ("auto", "off")


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "paper"  # the preset it started from, for the record
    variant: str = "flow"
    model: ModelConfig = field(default_factory=ModelConfig)
    epochs: int = 60
    batch_size: int = 16  # over all processes; each of N DDP processes takes batch_size / N
    optimizer: str = "ranger"
    lr: float = 1e-3
    weight_decay: float = 0.0
    schedule: str = "flat_cos"
    warmup_epochs: float = 0.0  # schedule "cosine" only
    min_lr_factor: float = 0.01  # the schedule's floor, as a fraction of lr
    grad_clip_norm: float = 1.0  # on the global gradient norm; 0 turns clipping off
    # Autocast: "bf16" (with channels-last memory), "fp32", or "auto": bf16 where the hardware has it natively
    # (CPUs with AMX or AVX512-BF16, CUDA GPUs with bf16), fp16 with loss scaling on older GPUs, fp32 elsewhere.
    precision: str = "auto"
    depth_weight: float = 0.0  # weight of the LiDAR depth loss beside the BCE (variant "depth" only)
    dice_weight: float = 0.0  # weight of a soft-Dice loss on the BEV output beside the BCE
    # c of the BCE's ENet weights 1 / ln(c + p): 1.02 (ENet's) weights a channel of p = 0.7 % positives 38 to 1.4;
    # a larger c weights them up less (1.1: 9.9 to 1.4), so a blur around each vehicle costs more (README, "Loss")
    enet_c: float = ENET_C
    # BCE weight multipliers for the cells of a class's objects (head "bev"), e.g. {"Van": 3, "Truck": 3}
    # for rare classes; empty: every cell as the ENet weights have it (the presets; see README, "Loss").
    # Given as a dict or (name, weight) pairs, kept as pairs so that the configuration stays hashable.
    class_weights: tuple[tuple[str, float], ...] = ()
    patience: int = 0  # stop after this many epochs without a better validation moving IoU; 0: never
    classes: str = "vehicles"  # "vehicles" (Car, Van, Truck; the paper's choice) or "all" labelled classes
    val_drives: tuple[
        str, ...
    ] = ()  # drive names or globs held out for validation; () with no split file: the last drive
    split_file: str | None = None  # JSON {"train": [...], "val": [...]} of drive names or globs
    flip_probability: float = 0.5  # horizontal flip about the principal point (see README, "Augmentation")
    # Flip averaging at inference (bevmod_model.mirror): "auto" scores each validation pass also flip-averaged and
    # the checkpoint keeps the better setting with its threshold (see README, "Flip averaging"); "off" never.
    flip_average: str = "auto"
    jitter: float = 0.2  # photometric: brightness, contrast and saturation factors in [1 - jitter, 1 + jitter]
    zoom: float = 0.0  # focal length times a factor in [1 - zoom, 1 + zoom], P told (views "ipm", "lift" only)
    seed: int = 0
    workers: int = 2  # processes that prepare the samples once, before the first epoch; changes speed, not results
    threads: int = 0  # CPU only: torch's intra-op threads per process; 0 = the usable CPUs over the processes
    device: str = "auto"
    pretrained: str | None = None  # a torchvision resnet18 state-dict file; None trains from scratch

    def __post_init__(self) -> None:
        object.__setattr__(self, "val_drives", tuple(self.val_drives))
        object.__setattr__(
            self, "class_weights", tuple((str(k), float(v)) for k, v in dict(self.class_weights).items())
        )
        choices = {
            "variant": VARIANTS,
            "precision": PRECISIONS,
            "classes": CLASS_SETS,
            "optimizer": OPTIMIZERS,
            "schedule": SCHEDULES,
            "device": DEVICES,
            "flip_average": FLIP_AVERAGE,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} {getattr(self, name)!r} is not one of {', '.join(allowed)}")
        if {k: getattr(self.model, k) for k in VARIANTS[self.variant]} != VARIANTS[self.variant]:
            raise ConfigError(f"the model configuration is not variant {self.variant!r} ({VARIANTS[self.variant]})")
        supervised = self.variant in DEPTH_SUPERVISED
        if supervised != (self.depth_weight > 0) or self.depth_weight < 0:
            raise ConfigError(
                f"depth weight {self.depth_weight} with variant {self.variant!r}",
                hint=f"variants {', '.join(DEPTH_SUPERVISED)} train their depth against LiDAR (weight > 0); "
                "the others have none to supervise (weight 0)",
            )
        if self.epochs < 1 or self.batch_size < 1 or min(self.workers, self.threads, self.seed, self.patience) < 0:
            raise ConfigError(
                f"need epochs >= 1, batch size >= 1, workers, threads, seed and patience >= 0; got {self.epochs}, "
                f"{self.batch_size}, {self.workers}, {self.threads}, {self.seed}, {self.patience}"
            )
        if self.dice_weight < 0:
            raise ConfigError(f"dice weight must be >= 0, got {self.dice_weight}")
        if not self.enet_c > 1:
            raise ConfigError(f"enet_c must be > 1 (the weights are 1 / ln(enet_c + p)), got {self.enet_c}")
        if self.class_weights:
            weights = dict(self.class_weights)
            if not set(weights) <= set(OBJECT_TYPES) or min(weights.values()) <= 0 or self.model.head != "bev":
                raise ConfigError(
                    f"class weights {weights} with head {self.model.head!r}",
                    hint=f"weights > 0 for classes among {', '.join(OBJECT_TYPES)}, for head 'bev' only "
                    "(the front-view labels have no class layer)",
                )
        if not (self.lr > 0 and self.weight_decay >= 0 and self.grad_clip_norm >= 0 and 0 <= self.min_lr_factor <= 1):
            raise ConfigError(
                f"need lr > 0, weight decay >= 0, grad clip >= 0, 0 <= min lr factor <= 1; got {self.lr}, "
                f"{self.weight_decay}, {self.grad_clip_norm}, {self.min_lr_factor}"
            )
        if not 0 <= self.zoom < 0.5:
            raise ConfigError(f"zoom must be in [0, 0.5), got {self.zoom}")
        if self.zoom and self.model.view_transform not in ("ipm", "lift"):
            raise ConfigError(
                f"zoom changes the camera, and view transform {self.model.view_transform!r} does not take it",
                hint="zoom the variants whose view transform uses P (ipm, lift, depth), or set zoom 0",
            )
        if not (0 <= self.flip_probability <= 1 and 0 <= self.jitter < 1 and self.warmup_epochs >= 0):
            raise ConfigError(
                f"need 0 <= flip probability <= 1, 0 <= jitter < 1, warmup >= 0; got {self.flip_probability}, "
                f"{self.jitter}, {self.warmup_epochs}"
            )
        grid = self.model.grid
        if self.flip_probability > 0 and not grid.symmetric:
            raise ConfigError(
                f"a horizontal flip mirrors the BEV grid about x = 0, and this grid spans x {grid.x_min}..{grid.x_max} m",
                hint="use a grid symmetric about the camera or flip probability 0",
            )
        if self.val_drives and self.split_file:
            raise ConfigError("give validation drives or a split file, not both")

    @property
    def measures_flip_average(self) -> bool:
        """Whether validation also scores flip-averaged: "auto", on a grid that mirrors onto itself."""
        return self.flip_average == "auto" and (self.model.head != "bev" or self.model.grid.symmetric)

    def with_changes(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        data.update(
            model=self.model.to_dict(), val_drives=list(self.val_drives), class_weights=dict(self.class_weights)
        )
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"unknown training configuration keys {unknown}", hint=f"known: {', '.join(sorted(known))}"
            )
        values = dict(data)
        if "model" in values:
            values["model"] = ModelConfig.from_dict(values["model"])
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(f"invalid training configuration: {exc}") from None


def _paper_model(variant: str) -> ModelConfig:
    return ModelConfig(**VARIANTS[variant])


def _tiny_model(variant: str) -> ModelConfig:
    return ModelConfig(
        **VARIANTS[variant],
        input_size=(320, 96),
        grid=BEVGrid(cell=0.5),
        encoder_width=16,
        decoder_widths=(64, 32, 16, 16, 8),
        lift_depth_bins=48,  # 1.5 m per bin to 70 m: finer than the depth the 320x96 image resolves beyond 25 m
    )


PRESETS = ("paper", "tiny")


DEFAULT_DEPTH_WEIGHT = 1.0
# Measured on the demo's drives (docs/experiments.md, "How much a moving cell weighs"): with ENet's 1.02 the
# moving cells outweigh the rest 27 to 1 and the lifted models paint a blur around each vehicle.
TINY_LIFTED_ENET_C = 1.10


def preset(name: str, variant: str = RECOMMENDED, **overrides: Any) -> TrainConfig:
    """The named preset for ``variant``, with ``overrides`` (TrainConfig fields) applied."""
    if name not in PRESETS:
        raise ConfigError(f"preset {name!r} is not one of {', '.join(PRESETS)}")
    if variant not in VARIANTS:
        raise ConfigError(f"variant {variant!r} is not one of {', '.join(VARIANTS)}")
    depth_weight = DEFAULT_DEPTH_WEIGHT if variant in DEPTH_SUPERVISED else 0.0
    if name == "paper":
        base = TrainConfig(preset="paper", variant=variant, model=_paper_model(variant), depth_weight=depth_weight)
    else:
        base = TrainConfig(
            preset="tiny",
            variant=variant,
            model=_tiny_model(variant),
            epochs=12,
            batch_size=4,
            lr=5e-3,
            workers=1,
            depth_weight=depth_weight,
            # For the lifted models only, where they were measured: the paper's rows keep the paper's loss. Soft Dice
            # beside the BCE, and ENet weights that weight the moving cells up less (docs/experiments.md, "The levers").
            dice_weight=1.0 if variant in LIFTED else 0.0,
            enet_c=TINY_LIFTED_ENET_C if variant in LIFTED else ENET_C,
        )
    return base.with_changes(**overrides)
