"""Quality against speed of every flow backend and preset, RAFT from a weights file beside DIS and Farnebäck.

    python -m benchmarks.bench_flow_quality [--weights raft-small.pth] [--out docs/results/flow.json]

End-point error (mean over pixels with known ground truth, in pixels) and
Fl-all (KITTI's outlier rate: the share of those pixels whose error is both
over 3 px and over 5 % of the true flow's length) on the real Middlebury
RubberWhale pair (../shared/flow-sample, or BEVMOD_SHARED) and on synthetic
drives with the exact ground-truth flow `bevmod synth --write-flow` makes
(seed 0; DIS's tuned preset was chosen on seed 3). Speed in pairs per second
at 621x188 and 1242x375 (synthetic frames, resized for the first): the
median wall time of one backend call in this process, every backend run in
turns on the same pairs in one run, OpenCV and torch with their default
threads. RAFT also runs its pairs in batches (``batch``) as the flow stage
does. Run it under the project's flock so that no other timing overlaps; the
JSON says whether the long background study was running.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from benchmarks.bench_flow import load
from benchmarks.common import machine
from bevmod_core import __version__
from bevmod_flow import BACKENDS, FlowConfig, read_flo
from bevmod_flow.middlebury import known_flow

SHARED = Path(os.environ.get("BEVMOD_SHARED", Path(__file__).resolve().parent.parent.parent / "shared"))
Pair = tuple[np.ndarray, np.ndarray, np.ndarray]  # prev RGB, next RGB, ground-truth flow (NaN or huge: unknown)
SIZES = ((621, 188), (1242, 375))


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


def errors(flow: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per known pixel: the end-point error and the true flow's length."""
    known = known_flow(truth)
    epe = np.linalg.norm(flow[known] - truth[known], axis=-1)
    return epe, np.linalg.norm(truth[known], axis=-1)


def quality(backend: Callable[..., Any], pairs: list[Pair]) -> dict[str, float]:
    """Mean EPE over pairs (each pair's mean over its pixels) and Fl-all over all pixels, in per cent."""
    epes, outliers, pixels = [], 0, 0
    for prev, nxt, truth in pairs:
        epe, length = errors(backend(prev, nxt), truth)
        epes.append(float(epe.mean()))
        outliers += int(np.count_nonzero((epe > 3) & (epe > 0.05 * length)))
        pixels += epe.size
    return {"epe": float(np.mean(epes)), "fl_all": 100 * outliers / pixels}


def speed(backend: Any, pairs: list[tuple[np.ndarray, np.ndarray]], batch: int = 1) -> float:
    """Pairs per second of CPU time: the median over calls of the CPU seconds per pair (one warm-up call first)."""
    many = getattr(backend, "flow_batch", None)

    def run(chunk: list[tuple[np.ndarray, np.ndarray]]) -> None:
        if many is not None:
            many([p for p, _ in chunk], [n for _, n in chunk])
        else:
            for p, n in chunk:
                backend(p, n)

    run(pairs[:batch])
    times = []
    for start in range(0, max(1, len(pairs) - batch + 1), batch):
        began = time.process_time()
        run(pairs[start : start + batch])
        times.append((time.process_time() - began) / min(batch, len(pairs) - start))
    return 1 / statistics.median(times)


def cpu() -> str:
    """The cores and CPU model, with its vector extensions that matter here (for the table's closing line)."""
    with open("/proc/cpuinfo") as f:
        info = f.read()
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), "?")
    flags = [flag for flag in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f" {flag}" in info]
    return f"{os.cpu_count()} cores of an {model} ({', '.join(flags) or 'no AVX2'})"


def background_study() -> bool:
    return subprocess.run(["pgrep", "-f", "repro-venv"], capture_output=True).returncode == 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=11, help="frames per synthetic drive")
    parser.add_argument("--weights", type=Path, default=SHARED / "flow-weights" / "raft-small.pth")
    parser.add_argument("--speed-pairs", type=int, default=8, help="synthetic pairs timed per size")
    parser.add_argument("--precision-pairs", type=int, default=0, help="synthetic pairs also scored in bf16")
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON (docs/results/flow.json)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    machine_line = machine()
    print(f"machine: {machine_line}")
    print(f"background study running: {background_study()}; {load()}")
    middlebury = [rubberwhale()]
    with tempfile.TemporaryDirectory() as tmp:
        synthetic = synthetic_pairs(Path(tmp), args.drives, args.frames)
    height, width = synthetic[0][0].shape[:2]
    zero = quality(lambda p, n: np.zeros((*p.shape[:2], 2), np.float32), synthetic)
    print(f"synthetic: {len(synthetic)} pairs at {width}x{height} (zero flow: EPE {zero['epe']:.3f} px); RubberWhale")

    timed = {
        size: [(cv2.resize(p, size, interpolation=cv2.INTER_AREA), cv2.resize(n, size, interpolation=cv2.INTER_AREA))
               for p, n, _ in synthetic[: args.speed_pairs]]
        for size in SIZES
    }  # fmt: skip
    configs: list[tuple[FlowConfig, int]] = []
    for name, entry in BACKENDS.items():
        if entry.learned:
            if args.weights.is_file():
                configs.append((FlowConfig(backend=name, weights=str(args.weights), device="cpu"), 1))
                configs.append((FlowConfig(backend=name, weights=str(args.weights), device="cpu", batch=4), 4))
            else:
                print(f"no RAFT rows: {args.weights} does not exist")
            continue
        configs += [(FlowConfig(backend=name, preset=preset), 1) for preset in entry.presets]

    rows = []
    print()
    print("| backend | preset | EPE RubberWhale | Fl-all RubberWhale | EPE synthetic | Fl-all synthetic "
          "| pairs/s 621×188 | pairs/s 1242×375 |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for config, batch in configs:
        backend = config.make_backend()
        entry = BACKENDS[config.backend]
        preset = str(backend.params["preset"])
        row: dict[str, Any] = {
            "backend": config.backend,
            "preset": preset,
            "default": config.backend == "dis" and preset == entry.default_preset,
            "params": backend.params,
            "batch": batch,
        }
        if batch == 1:
            row["rubberwhale"] = quality(backend, middlebury)
            row["synthetic"] = quality(backend, synthetic)
        row["pairs_per_second"] = {f"{w}x{h}": speed(backend, timed[(w, h)], batch) for w, h in SIZES}
        rows.append(row)
        rw, sy, pps = row.get("rubberwhale"), row.get("synthetic"), row["pairs_per_second"]
        cells = [f"{rw['epe']:.3f}", f"{rw['fl_all']:.2f} %", f"{sy['epe']:.3f}", f"{sy['fl_all']:.2f} %"] if rw and sy \
            else ["", "", "", ""]  # fmt: skip
        label = preset + (f", batch {batch}" if batch > 1 else "")
        print(f"| {config.backend} | {label} | " + " | ".join(cells) + " | "
              + " | ".join(f"{v:.2f}" for v in pps.values()) + " |", flush=True)  # fmt: skip
    result = {
        "bevmod_version": __version__,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_line,
        "cpu": cpu(),
        "background_study_running": background_study(),
        "load_after": load(),
        "command": "python -m benchmarks.bench_flow_quality" + (f" --out {args.out}" if args.out else ""),
        "synthetic": {"pairs": len(synthetic), "size": [width, height], "drives": args.drives, "seed": 0,
                      "zero_flow": zero},
        "speed": {"pairs": args.speed_pairs, "sizes": [list(s) for s in SIZES],
                  "how": "median CPU seconds per pair, one OpenCV and one torch thread"},
        "weights": {"file": args.weights.name, "sha256": next((r["params"]["weights_sha256"] for r in rows if r["backend"] == "raft"), None)},
        "rows": rows,
    }  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.weights.is_file():
        result["precision_cost"] = precision_cost(args.weights, middlebury, synthetic[: args.precision_pairs])
        if args.out:
            args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.out:
        print(f"wrote {args.out}")


def precision_cost(weights: Path, middlebury: list[Pair], synthetic: list[Pair]) -> dict[str, Any]:
    """RAFT's EPE in bf16 beside fp32 on the same pairs: what the precision costs where it pays (a GPU; on a CPU
    without native bf16 it is only much slower, so few pairs)."""
    cost: dict[str, Any] = {"synthetic_pairs": len(synthetic)}
    for precision in ("fp32", "bf16"):
        config = FlowConfig(backend="raft", weights=str(weights), device="cpu", params={"precision": precision})
        backend = config.make_backend()
        cost[precision] = {"rubberwhale": quality(backend, middlebury)}
        if synthetic:
            cost[precision]["synthetic"] = quality(backend, synthetic)
        print(f"raft small {precision}: {cost[precision]}", flush=True)
    return cost


if __name__ == "__main__":
    main()
