"""`TrainingRecord`: what a checkpoint says about how it was trained, typed and versioned.

Every stage that reads a checkpoint (eval, predict, the chain) reads this,
never a free-form dict: the variant and preset, the classes it learned, the
identities of the labels and flow cache it trained on (and the flow settings,
so that prediction computes the flow the network learned from even where the
cache is gone), the split by drive, the decision threshold chosen on the
validation drives, and the epoch with its validation figures. The training
package writes it (`bevmod_train`); the model package owns its format.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from bevmod_core.errors import ConfigError

RECORD_FORMAT = "bevmod.training-record/1"
DEFAULT_THRESHOLD = 0.5  # on each output channel's sigmoid, where no threshold was chosen


@dataclass(frozen=True)
class ArtifactRef:
    """An input artifact: where it was and its ``artifact_id`` (the identity later stages compare)."""

    path: str
    artifact_id: str


@dataclass(frozen=True)
class TrainingRecord:
    variant: str = "unknown"  # bevmod_train's variant name (e.g. "flow", "front", "depth")
    preset: str = "none"
    classes: tuple[str, ...] | None = None  # the classes of the targets; None: every labelled class
    labels: ArtifactRef | None = None
    flow: ArtifactRef | None = None
    flow_settings: dict[str, Any] | None = (
        None  # the flow cache's config (backend, params, scale): see FlowConfig.of_cache
    )
    train_drives: tuple[str, ...] = ()
    val_drives: tuple[str, ...] = ()
    threshold: float = DEFAULT_THRESHOLD  # decision threshold on the moving/static sigmoids, chosen on val_drives
    threshold_chosen_on: str | None = None  # how the threshold was chosen, in words; None: the default 0.5
    # Flip averaging (bevmod_model.mirror) at inference: on where it scored better on val_drives; ``threshold`` is
    # the one chosen for this setting, ``threshold_other_flip`` the one chosen for the other (None: not measured).
    flip_average: bool = False
    threshold_other_flip: float | None = None
    epoch: int | None = None
    metrics: dict[str, Any] = field(default_factory=dict)  # validation figures of that epoch
    best: dict[str, Any] = field(default_factory=dict)  # the run's best epoch so far
    depth_supervision: str | None = None  # how the depth head was supervised (None: not at all), in words
    train_config: dict[str, Any] = field(default_factory=dict)  # the whole training configuration, as recorded
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("classes", "train_drives", "val_drives"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(value))
        for name in ("labels", "flow"):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, ArtifactRef(**value))
        for threshold in (self.threshold, self.threshold_other_flip):
            if threshold is not None and not 0 < threshold < 1:
                raise ConfigError(f"decision threshold {threshold} is not in (0, 1)")

    def threshold_for(self, flip_average: bool) -> float:
        """The threshold chosen for this flip setting; the recorded one where the other was not measured."""
        if flip_average == self.flip_average or self.threshold_other_flip is None:
            return self.threshold
        return self.threshold_other_flip

    @property
    def known_inputs(self) -> bool:
        """Whether the record says what the network trained on (a checkpoint saved outside training does not)."""
        return self.labels is not None

    def trained_on(self, labels_artifact_id: str) -> bool:
        """Whether it trained on the labels with this ``artifact_id``."""
        return self.labels is not None and self.labels.artifact_id == labels_artifact_id

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["format"] = RECORD_FORMAT
        for name in ("classes", "train_drives", "val_drives"):
            data[name] = None if data[name] is None else list(data[name])
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainingRecord:
        values = dict(data)
        found = values.pop("format", None)
        if found != RECORD_FORMAT:
            raise ConfigError(f"training record format {found!r} is not {RECORD_FORMAT!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown training record keys {unknown}")
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(f"invalid training record: {exc}") from None
