"""`bevmod label` throughput at KITTI's size, with LiDAR depth: frames/s per process, the merge, and what that
means for all of KITTI raw (about 45,000 frames in 150 drives) on one machine and on N in shards.

    python -m benchmarks.bench_label_rate                          # makes 2 drives x 40 frames at 1242x375 (bevmod synth)
    python -m benchmarks.bench_label_rate --root R                 # reuse drives written before
    python -m benchmarks.bench_label_rate --workers 2 --machines 10

Each figure comes from `label_kitti` on synthetic drives with Velodyne scans (1242x375 PNGs of about 0.6 MB,
scans of about 124,000 points, as KITTI's): labelling (per-drive parts, in one process) is timed apart from
the merge (one process for any number of shards), and depth off beside depth on shows what the projection
costs. The machine and its load average are printed beside the figures: the machines are shared.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine
from bevmod_core.kitti import find_drives
from bevmod_core.progress import NullProgress
from bevmod_label import LabelConfig, label_kitti
from bevmod_label.drive_parts import content_sha256

KITTI_FRAMES, KITTI_DRIVES = 45_000, 150


def load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


class MergeClock(NullProgress):
    """Notes when the merge starts, so that labelling and merging are timed apart."""

    def __init__(self) -> None:
        self.merge_started: float | None = None

    def start(self, key: str, description: str, total: int | None) -> None:
        if key == "merge":
            self.merge_started = time.perf_counter()


def run(root: Path, out: Path, config: LabelConfig, workers: int) -> tuple[float, float, int]:
    """(seconds labelling, seconds merging, frames)."""
    clock = MergeClock()
    started = time.perf_counter()
    summary = label_kitti(root, out, config, workers=workers, progress=clock)
    ended = time.perf_counter()
    assert clock.merge_started is not None
    return clock.merge_started - started, ended - clock.merge_started, summary.frames


def hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, help="KITTI root of 1242x375 synthetic drives with Velodyne scans")
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2, help="processes per machine for the extrapolation")
    parser.add_argument("--machines", type=int, default=10, help="machines running shards, for the extrapolation")
    args = parser.parse_args()
    print(machine())
    print(f"before: {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        root = args.root
        if root is None:
            from bevmod_synth import SynthConfig, generate

            root = work / "kitti"
            started = time.perf_counter()
            generate(root, SynthConfig(args.drives, args.frames, seed=12, image_size=(1242, 375)))
            print(
                f"made {args.drives} drives x {args.frames} frames at 1242x375 in {time.perf_counter() - started:.0f} s"
            )
        drives = find_drives(root)
        started = time.perf_counter()
        for drive in drives:
            content_sha256(drive, depth=True)
        hashing = time.perf_counter() - started
        frames = sum(d.num_frames for d in drives)
        print(f"content hash (images and scans): {frames / hashing:.0f} frames/s, one process")

        figures = {}
        for name, config, workers in [
            ("depth on, 1 process", LabelConfig(), 1),
            ("depth off, 1 process", LabelConfig(depth=False), 1),
            (f"depth on, {min(args.workers, len(drives))} processes", LabelConfig(), args.workers),
        ]:
            labelling, merging, n = run(root, work / "out.mcap", config, workers)
            size = (work / "out.mcap").stat().st_size
            figures[name] = (n / labelling, n / merging)
            print(
                f"{name}: labelling {n / labelling:.1f} frames/s, merge {n / merging:.1f} frames/s "
                f"({n} frames, {labelling:.1f} s + {merging:.1f} s, {size / n / 1e3:.0f} kB/frame), {load()}"
            )
        (work / "out.mcap").unlink()

    per_process, merge = figures["depth on, 1 process"]
    p, m = args.workers, args.machines
    print(
        f"all of KITTI raw ({KITTI_FRAMES} frames, {KITTI_DRIVES} drives), depth on, extrapolated from the "
        f"per-process rate {per_process:.1f} frames/s and the merge's {merge:.1f} frames/s:"
    )
    one = KITTI_FRAMES / (p * per_process) + KITTI_FRAMES / merge
    print(f"  one machine, {p} processes: {hours(one)} (labelling {hours(KITTI_FRAMES / (p * per_process))})")
    shard = KITTI_FRAMES / (m * p * per_process)
    final = KITTI_FRAMES / merge + KITTI_FRAMES / (p * frames / hashing)
    print(
        f"  {m} machines x {p} processes in shards: {hours(shard + final)} "
        f"({hours(shard)} per shard, then {hours(final)} for the final run: hashing every input again and merging)"
    )
    print(f"after: {load()}")


if __name__ == "__main__":
    main()
