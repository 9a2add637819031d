"""Quality against speed of every flow backend and preset: the table in packages/flow/README.md.

    python benchmarks/bench_flow_quality.py

End-point error (mean over pixels with known ground truth, in pixels) on the
real Middlebury RubberWhale pair (../shared/flow-sample, or BEVMOD_SHARED) and
on synthetic drives with ground-truth flow made here with `bevmod synth
--write-flow` (seed 0; the tuned preset was chosen on seed 3), and the time
per frame at 1242x375: the median over the synthetic pairs of the CPU time of
the backend call with one OpenCV thread (CPU time, because this machine is
shared and wall time swings with the other load).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from bench_flow import machine

from bevmod_flow import BACKENDS, FlowConfig, endpoint_error, read_flo

SHARED = Path(os.environ.get("BEVMOD_SHARED", Path(__file__).resolve().parent.parent.parent / "shared"))
Pair = tuple[np.ndarray, np.ndarray, np.ndarray]  # prev RGB, next RGB, ground-truth flow


def _read(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise FileNotFoundError(path)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if flags == cv2.IMREAD_COLOR else image


def rubberwhale() -> Pair:
    folder = SHARED / "flow-sample" / "middlebury"
    prev, nxt = (_read(folder / "other-data" / "RubberWhale" / name) for name in ("frame10.png", "frame11.png"))
    return prev, nxt, read_flo(folder / "other-gt-flow" / "RubberWhale" / "flow10.flo")


def synthetic_pairs(folder: Path, drives: int, frames: int) -> list[Pair]:
    """Every frame pair of synthetic drives at 1242x375 with its ground-truth flow (invalid pixels unknown)."""
    from bevmod_synth import SynthConfig, generate

    summary = generate(folder, SynthConfig(drives=drives, frames=frames, seed=0, write_velodyne=False, write_flow=True))
    pairs = []
    for drive in summary.drives:
        for truth_path in sorted((drive.path / "flow").glob("*.flo")):
            frame = int(truth_path.stem)
            prev, nxt = (_read(drive.path / "image_02" / "data" / f"{f:010d}.png") for f in (frame - 1, frame))
            truth = read_flo(truth_path)
            valid = _read(truth_path.with_name(f"{frame:010d}_valid.png"), cv2.IMREAD_GRAYSCALE) > 0
            truth[~valid] = np.nan
            pairs.append((prev, nxt, truth))
    return pairs


def evaluate(config: FlowConfig, pairs: list[Pair]) -> tuple[float, float]:
    """(mean end-point error, median CPU seconds per pair) of ``config`` over ``pairs``."""
    backend = config.make_backend()
    errors, seconds = [], []
    for prev, nxt, truth in pairs:
        start = time.process_time()
        flow = backend(prev, nxt)
        seconds.append(time.process_time() - start)
        errors.append(endpoint_error(flow, truth))
    return float(np.mean(errors)), float(np.median(seconds))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=11, help="frames per synthetic drive")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    cv2.setNumThreads(1)
    middlebury = [rubberwhale()]
    with tempfile.TemporaryDirectory() as tmp:
        synthetic = synthetic_pairs(Path(tmp), args.drives, args.frames)
    height, width = synthetic[0][0].shape[:2]
    zero = np.mean([endpoint_error(np.zeros_like(truth), truth) for _, _, truth in synthetic])
    print(
        f"synthetic: {len(synthetic)} pairs at {width}x{height} (EPE of zero flow {zero:.3f} px); RubberWhale 584x388"
    )
    print()
    print("| backend | preset | EPE RubberWhale (px) | EPE synthetic (px) | CPU ms per frame at 1242×375 |")
    print("|---|---|---|---|---|")
    for name, entry in BACKENDS.items():
        for preset in entry.presets:
            config = FlowConfig(backend=name, preset=preset)
            epe_real, _ = evaluate(config, middlebury)
            epe_synth, seconds = evaluate(config, synthetic)
            default = " (default)" if preset == entry.default_preset else ""
            print(f"| {name} | {preset}{default} | {epe_real:.3f} | {epe_synth:.3f} | {1000 * seconds:.1f} |")


if __name__ == "__main__":
    main()
