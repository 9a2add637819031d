"""Optical-flow backends behind one small interface, and the registry that names them.

A backend is a callable ``backend(prev_rgb, next_rgb) -> (H, W, 2) float32``
giving, for each pixel of ``prev_rgb``, its displacement (u right, v down, in
pixels) into ``next_rgb``. ``params`` holds everything that decides the
result, so the cache can tell fields computed with other settings apart. A
learned backend (``raft``, `bevmod_flow.raft`) also takes a weights file,
a device and a batch size, which `FlowConfig` carries beside the
parameters: ``params`` names the weights by their SHA-256, not by path, so
the file may move. A backend may also have ``flow_batch(prevs, nexts)``,
which the stage calls with the pairs of a segment, and ``max_workers``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import cv2
import numpy as np

from bevmod_core.errors import ConfigError


class FlowBackend(Protocol):
    """A flow method. It may also have ``prepare(rgb)``: the part of its work that depends on one frame only (grey
    conversion for the OpenCV backends), which the stage runs once per frame, ahead of the flow, and whose
    result the backend then takes in place of the RGB frame."""

    name: str

    @property
    def params(self) -> dict[str, Any]:
        """JSON-able settings that fully decide the output (stored in the cache)."""

    def __call__(self, prev_rgb: np.ndarray, next_rgb: np.ndarray) -> np.ndarray:
        """Flow from ``prev_rgb`` to ``next_rgb`` (both RGB uint8 (H, W, 3)): float32 (H, W, 2)."""


def _gray(rgb: np.ndarray) -> np.ndarray:
    """Grey uint8 of an RGB frame; a grey frame (already prepared) passes as it is."""
    if rgb.ndim == 2 and rgb.dtype == np.uint8:
        return rgb
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ConfigError(
            f"flow needs RGB uint8 images of shape (H, W, 3) (or grey (H, W)), got {rgb.dtype} {rgb.shape}"
        )
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def _check_pair(prev_rgb: np.ndarray, next_rgb: np.ndarray) -> None:
    if prev_rgb.shape != next_rgb.shape:
        raise ConfigError(f"the two images of a flow pair differ in size: {prev_rgb.shape} and {next_rgb.shape}")


class DISFlow:
    """OpenCV's Dense Inverse Search (Kroeger et al., ECCV 2016): patch matching over a pyramid, then variational refinement.

    ``ultrafast``, ``fast`` and ``medium`` are OpenCV's own presets, written
    out. ``tuned`` is medium with 40 instead of 25 gradient-descent steps per
    patch, which the large displacements of driving need: chosen on synthetic
    drives (``benchmarks/bench_flow_quality.py``, the table in docs/flow.md), it
    lowers the error there for about a tenth more time and keeps medium's on
    Middlebury.
    """

    name = "dis"
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "ultrafast": {
            "finest_scale": 2,
            "patch_size": 8,
            "patch_stride": 4,
            "gradient_descent_iterations": 12,
            "variational_refinement_iterations": 0,
        },
        "fast": {
            "finest_scale": 2,
            "patch_size": 8,
            "patch_stride": 4,
            "gradient_descent_iterations": 16,
            "variational_refinement_iterations": 5,
        },
        "medium": {
            "finest_scale": 1,
            "patch_size": 8,
            "patch_stride": 3,
            "gradient_descent_iterations": 25,
            "variational_refinement_iterations": 5,
        },
        "tuned": {
            "finest_scale": 1,
            "patch_size": 8,
            "patch_stride": 3,
            "gradient_descent_iterations": 40,
            "variational_refinement_iterations": 5,
        },
    }
    DEFAULT_PRESET = "tuned"
    # Shared by all presets in OpenCV; settable like the rest.
    COMMON: ClassVar[dict[str, Any]] = {
        "variational_refinement_alpha": 20.0,
        "variational_refinement_delta": 5.0,
        "variational_refinement_gamma": 10.0,
        "use_mean_normalization": True,
        "use_spatial_propagation": True,
    }

    def __init__(self, preset: str = DEFAULT_PRESET, **overrides: Any):
        self.params = _resolve(self.name, self.PRESETS, preset, overrides, common=self.COMMON)
        p = self.params
        dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(int(p["finest_scale"]))
        dis.setPatchSize(int(p["patch_size"]))
        dis.setPatchStride(int(p["patch_stride"]))
        dis.setGradientDescentIterations(int(p["gradient_descent_iterations"]))
        dis.setVariationalRefinementIterations(int(p["variational_refinement_iterations"]))
        dis.setVariationalRefinementAlpha(float(p["variational_refinement_alpha"]))
        dis.setVariationalRefinementDelta(float(p["variational_refinement_delta"]))
        dis.setVariationalRefinementGamma(float(p["variational_refinement_gamma"]))
        dis.setUseMeanNormalization(bool(p["use_mean_normalization"]))
        dis.setUseSpatialPropagation(bool(p["use_spatial_propagation"]))
        self.opencv = dis  # the configured cv2.DISOpticalFlow, for timing the bare call

    prepare = staticmethod(_gray)

    def __call__(self, prev_rgb: np.ndarray, next_rgb: np.ndarray) -> np.ndarray:
        _check_pair(prev_rgb, next_rgb)
        return self.opencv.calc(_gray(prev_rgb), _gray(next_rgb), None)  # type: ignore[call-overload]  # the stubs omit None


class FarnebackFlow:
    """OpenCV's Farnebäck (SCIA 2003): polynomial expansion of neighbourhoods over an image pyramid.

    ``opencv`` is the setting of OpenCV's own tutorial; ``large`` adds
    pyramid levels and a wider window for the large displacements of driving.
    """

    name = "farneback"
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "opencv": {
            "pyr_scale": 0.5,
            "levels": 3,
            "winsize": 15,
            "iterations": 3,
            "poly_n": 5,
            "poly_sigma": 1.2,
            "gaussian_window": False,
        },
        "large": {
            "pyr_scale": 0.5,
            "levels": 5,
            "winsize": 21,
            "iterations": 5,
            "poly_n": 7,
            "poly_sigma": 1.5,
            "gaussian_window": True,
        },
    }
    DEFAULT_PRESET = "opencv"

    def __init__(self, preset: str = DEFAULT_PRESET, **overrides: Any):
        self.params = _resolve(self.name, self.PRESETS, preset, overrides)

    prepare = staticmethod(_gray)

    def __call__(self, prev_rgb: np.ndarray, next_rgb: np.ndarray) -> np.ndarray:
        _check_pair(prev_rgb, next_rgb)
        p = self.params
        flags = cv2.OPTFLOW_FARNEBACK_GAUSSIAN if p["gaussian_window"] else 0
        return cv2.calcOpticalFlowFarneback(
            _gray(prev_rgb),
            _gray(next_rgb),
            None,
            float(p["pyr_scale"]),
            int(p["levels"]),
            int(p["winsize"]),
            int(p["iterations"]),
            int(p["poly_n"]),
            float(p["poly_sigma"]),
            flags,
        )


def _resolve(
    name: str,
    presets: Mapping[str, Mapping[str, Any]],
    preset: str,
    overrides: Mapping[str, Any],
    common: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The preset's name and parameters with ``overrides`` applied; an unknown preset or parameter is a config error."""
    if preset not in presets:
        raise ConfigError(f"backend {name!r} has no preset {preset!r}", hint=f"presets: {', '.join(presets)}")
    base = {**(common or {}), **presets[preset]}
    unknown = sorted(set(overrides) - set(base))
    if unknown:
        raise ConfigError(
            f"backend {name!r} has no parameter {', '.join(unknown)}", hint=f"parameters: {', '.join(base)}"
        )
    return {"preset": preset, **base, **overrides}


@dataclass(frozen=True)
class BackendEntry:
    """How to make a backend by name: ``make(preset, **overrides)``, its presets and the default one.

    A ``learned`` one's ``make`` also takes ``weights``, ``device`` and ``batch``.
    """

    make: Callable[..., FlowBackend]
    presets: tuple[str, ...]
    default_preset: str
    learned: bool = False


BACKENDS: dict[str, BackendEntry] = {}


def register_backend(
    name: str, make: Callable[..., FlowBackend], presets: tuple[str, ...], default_preset: str, learned: bool = False
) -> None:
    BACKENDS[name] = BackendEntry(make, presets, default_preset, learned)


def _make_raft(preset: str, **options: Any) -> FlowBackend:
    from bevmod_flow.raft import RAFTFlow  # torch is imported by the RAFT backend only

    return RAFTFlow(preset, **options)


register_backend(DISFlow.name, DISFlow, tuple(DISFlow.PRESETS), DISFlow.DEFAULT_PRESET)
register_backend(FarnebackFlow.name, FarnebackFlow, tuple(FarnebackFlow.PRESETS), FarnebackFlow.DEFAULT_PRESET)
register_backend("raft", _make_raft, ("auto", "small", "large"), "auto", learned=True)
DEFAULT_BACKEND = DISFlow.name


@dataclass(frozen=True)
class FlowConfig:
    """What flow to compute: a backend by name, its preset (None: the backend's default) and overrides, and the scale.

    At ``scale`` s both images are resized to round(s·W) × round(s·H) before
    the backend runs, so u, v are in pixels of that resized grid. ``weights``,
    ``device`` and ``batch`` are for a learned backend: its weights file,
    where it runs (auto: CUDA when there is one) and the pairs per forward pass.
    """

    backend: str = DEFAULT_BACKEND
    preset: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    scale: float = 1.0
    weights: str | None = None
    device: str = "auto"
    batch: int | None = None  # None: the backend's default

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown flow backend {self.backend!r}", hint=f"backends: {', '.join(BACKENDS)}")
        if not 0 < self.scale <= 1:
            raise ConfigError(f"flow scale must be in (0, 1], got {self.scale}")

    def make_backend(self) -> FlowBackend:
        entry = BACKENDS[self.backend]
        preset = self.preset or entry.default_preset
        if entry.learned:
            return entry.make(preset, **self.params, weights=self.weights, device=self.device, batch=self.batch)
        if self.weights is not None:
            raise ConfigError(f"flow backend {self.backend!r} takes no weights file", hint="--weights is for raft")
        return entry.make(preset, **self.params)

    def make_function(self) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """``(prev_rgb, next_rgb) -> field`` at this scale, with one backend built once (what prediction calls per frame)."""
        return functools.partial(flow_at_scale, self.make_backend(), scale=self.scale)

    @classmethod
    def of_cache(
        cls, cache_config: Mapping[str, Any], weights: str | Path | None = None, device: str = "auto"
    ) -> FlowConfig:
        """The configuration that computes flow as a cache's was computed (its provenance ``config``, also in checkpoints).

        A backend's ``params`` name its preset beside the values that decide the field (for a learned one, its
        weights' SHA-256, which the file must match). ``weights``: the weights file where it is not where the cache
        says it was (``weights_file``).
        """
        params = dict(cache_config["params"])
        preset = params.pop("preset", None)
        weights = weights if weights is not None else cache_config.get("weights_file")
        return cls(
            backend=cache_config["backend"],
            preset=preset,
            params=params,
            scale=float(cache_config["scale"]),
            weights=None if weights is None else str(weights),
            device=device,
        )


def field_size(image_size: tuple[int, int], scale: float) -> tuple[int, int]:
    """(W, H) of the flow field computed at ``scale`` from images of ``image_size`` (W, H)."""
    width, height = image_size
    return max(1, round(width * scale)), max(1, round(height * scale))


def resize_for_flow(rgb: np.ndarray, scale: float) -> np.ndarray:
    if scale == 1:
        return rgb
    width, height = field_size((rgb.shape[1], rgb.shape[0]), scale)
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


def prepare_frame(backend: FlowBackend, rgb: np.ndarray, scale: float) -> np.ndarray:
    """One frame as ``backend`` takes it: resized to ``scale``, then its ``prepare`` (if it has one)."""
    prepare = getattr(backend, "prepare", None)
    resized = resize_for_flow(rgb, scale)
    return prepare(resized) if prepare is not None else resized


def flow_at_scale(backend: FlowBackend, prev_rgb: np.ndarray, next_rgb: np.ndarray, scale: float) -> np.ndarray:
    """``backend`` on both images resized to ``scale``: float32 (h, w, 2), u, v in pixels of the resized grid."""
    return backend(prepare_frame(backend, prev_rgb, scale), prepare_frame(backend, next_rgb, scale))


def compute_flow(prev_rgb: np.ndarray, next_rgb: np.ndarray, config: FlowConfig | None = None) -> np.ndarray:
    """The flow of one image pair (RGB uint8) from ``prev_rgb`` to ``next_rgb`` with ``config`` (default: `FlowConfig()`)."""
    config = config or FlowConfig()
    return flow_at_scale(config.make_backend(), prev_rgb, next_rgb, config.scale)
