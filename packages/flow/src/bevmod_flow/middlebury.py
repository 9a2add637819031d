"""The Middlebury flow format (``.flo``) and the end-point error, as the benchmark defines them (Baker et al., IJCV 2011).

A ``.flo`` file is little-endian: float32 202021.25 (the bytes "PIEH"),
int32 width, int32 height, then float32 (u, v) interleaved row by row.
Pixels whose |u| or |v| exceeds 1e9 are unknown and left out of the error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bevmod_core.errors import InputError

FLO_MAGIC = 202021.25
UNKNOWN_FLOW_THRESHOLD = 1e9


def read_flo(path: str | Path) -> np.ndarray:
    """A ``.flo`` file as float32 (H, W, 2)."""
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < 12 or np.frombuffer(raw, "<f4", 1)[0] != FLO_MAGIC:
        raise InputError("not a Middlebury .flo file (no 202021.25 magic)", path)
    width, height = (int(n) for n in np.frombuffer(raw, "<i4", 2, offset=4))
    expected = 12 + 8 * width * height
    if width <= 0 or height <= 0 or len(raw) != expected:
        raise InputError(
            f".flo header says {width}x{height} ({expected} bytes) but the file has {len(raw)} bytes", path
        )
    return np.frombuffer(raw, "<f4", offset=12).reshape(height, width, 2).astype(np.float32)


def write_flo(path: str | Path, flow: np.ndarray) -> None:
    height, width, _ = flow.shape
    with open(path, "wb") as f:
        f.write(np.float32(FLO_MAGIC).astype("<f4").tobytes())
        f.write(np.array([width, height], "<i4").tobytes())
        f.write(np.ascontiguousarray(flow, "<f4").tobytes())


def known_flow(flow: np.ndarray) -> np.ndarray:
    """bool (H, W): pixels with a finite flow of at most 1e9 in both components."""
    flow = np.asarray(flow)
    return np.all(np.isfinite(flow) & (np.abs(flow) <= UNKNOWN_FLOW_THRESHOLD), axis=-1)


def endpoint_error(flow: np.ndarray, truth: np.ndarray) -> float:
    """Mean Euclidean distance between ``flow`` and ``truth`` (both (H, W, 2)) over the pixels where ``truth`` is known."""
    if flow.shape != truth.shape:
        raise ValueError(f"flow {flow.shape} and ground truth {truth.shape} differ in shape")
    known = known_flow(truth)
    if not known.any():
        raise ValueError("the ground truth has no known pixel")
    error = np.linalg.norm(flow.astype(np.float64) - truth.astype(np.float64), axis=-1)
    return float(error[known].mean())
