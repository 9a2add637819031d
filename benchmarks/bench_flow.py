"""Speed of `bevmod flow`: the stage against the bare OpenCV call on the same frames, reading the cache,
and the cache's compression (size against read speed).

    python benchmarks/bench_flow.py                      # synthetic drives at 1242x375 (bevmod synth, then bevmod label)
    python benchmarks/bench_flow.py --labels labels.mcap # your own labels MCAP

The bare call is `cv2.DISOpticalFlow.calc` on grey frames already decoded in
memory, one OpenCV thread; the stage with one worker runs in this process
with one OpenCV thread too, so the difference is the stage's overhead
(decoding the frames from the MCAP, float16 conversion, compression, the
part files and the final merge).
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

import cv2
import h5py
import numpy as np

from bevmod_core.flowcache import CHUNK_FILTERS, FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig, flow_cache
from bevmod_flow.stage import default_workers, flow_frames

COMPRESSIONS = {
    "none": {},
    "lzf": {"compression": "lzf"},
    "shuffle+lzf": {"compression": "lzf", "shuffle": True},
    "gzip 1": {"compression": "gzip", "compression_opts": 1},
    "shuffle+gzip 1": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
    "shuffle+gzip 4": {"compression": "gzip", "compression_opts": 4, "shuffle": True},
    "shuffle+gzip 9": {"compression": "gzip", "compression_opts": 9, "shuffle": True},
    "shuffle+gzip 4+fletcher32": {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True},
}


def machine() -> str:
    try:
        torch = version("torch")
    except Exception:  # torch is not a dependency of the flow stage
        torch = "not installed"
    return (
        f"{platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs "
        f"({default_workers()} usable), python {platform.python_version()}, numpy {np.__version__}, "
        f"opencv {cv2.__version__}, h5py {h5py.__version__} (HDF5 {h5py.version.hdf5_version}), torch {torch}"
    )


def synthetic_labels(folder: Path, drives: int, frames: int) -> Path:
    """Label `drives` synthetic drives of `frames` frames at 1242x375."""
    from bevmod_label import label_kitti
    from bevmod_synth import SynthConfig, synthesize

    root = folder / "kitti"
    synthesize(root, SynthConfig(drives=drives, frames=frames, write_velodyne=True))
    labels = folder / "labels.mcap"
    label_kitti(root, labels, workers=default_workers())
    return labels


def bare_opencv(labels: Path, config: FlowConfig) -> tuple[float, int, tuple[int, int]]:
    """Frames per second of the configured cv2 DIS call alone, on grey frames decoded beforehand."""
    backend = config.make_backend()
    with LabelsReader(labels) as reader:
        pairs = [
            (reader.image(drive, frame - 1), reader.image(drive, frame))
            for drive, frames in flow_frames(reader.frames).items()
            for frame in frames
        ]
    grey = [(cv2.cvtColor(a, cv2.COLOR_RGB2GRAY), cv2.cvtColor(b, cv2.COLOR_RGB2GRAY)) for a, b in pairs]
    dis = backend.opencv  # type: ignore[attr-defined]
    start = time.perf_counter()
    for a, b in grey:
        dis.calc(a, b, None)
    seconds = time.perf_counter() - start
    height, width = pairs[0][0].shape[:2]
    return len(grey) / seconds, len(grey), (width, height)


def stage(labels: Path, out: Path, config: FlowConfig, workers: int) -> float:
    out.unlink(missing_ok=True)
    summary = flow_cache(labels, out, config, workers=workers)
    return summary.frames_per_second


def cached_reads(path: Path, shuffled: bool) -> float:
    with FlowCacheReader(path) as cache:
        keys = cache.frames()
        if shuffled:
            random.Random(0).shuffle(keys)
        best = 0.0
        for _ in range(3):
            start = time.perf_counter()
            for key in keys:
                cache.flow(*key)
            best = max(best, len(keys) / (time.perf_counter() - start))
        return best


def compression_table(cache_path: Path, folder: Path) -> list[tuple[str, float, float, float]]:
    """(name, MiB per frame, ratio, read frames/s) of the cache's fields stored with each filter set."""
    with FlowCacheReader(cache_path) as cache:
        fields = [cache.flow(*key).astype(np.float16) for key in cache.frames()]
    rows = []
    for name, filters in COMPRESSIONS.items():
        path = folder / "compression.h5"
        with h5py.File(path, "w") as f:
            data = f.create_dataset(
                "flow", shape=(len(fields), *fields[0].shape), dtype=np.float16, chunks=(1, *fields[0].shape), **filters
            )
            for row, field in enumerate(fields):
                data[row] = field
        size = path.stat().st_size
        with h5py.File(path, "r", rdcc_nbytes=0) as f:  # no chunk cache: every read decodes its chunk
            data = f["flow"]
            fps = 0.0
            for _ in range(3):  # best of three passes: the machine is shared
                start = time.perf_counter()
                for row in range(len(fields)):
                    data[row].astype(np.float32)
                fps = max(fps, len(fields) / (time.perf_counter() - start))
        raw = sum(field.nbytes for field in fields)
        rows.append((name, size / len(fields) / 2**20, raw / size, fps))
        path.unlink()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=Path, help="a labels MCAP (default: synthetic drives made here)")
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=31, help="frames per synthetic drive")
    parser.add_argument("--preset", default=None, help="DIS preset (default: the default preset)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    config = FlowConfig(preset=args.preset)
    workers = default_workers()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        labels = args.labels or synthetic_labels(folder, args.drives, args.frames)
        cv2.setNumThreads(1)
        bare_fps, pairs, (width, height) = bare_opencv(labels, config)
        one = stage(labels, folder / "one.h5", config, workers=1)
        many = stage(labels, folder / "many.h5", config, workers=workers)
        backend = config.make_backend()
        print(f"frames: {pairs} pairs at {width}x{height}, {backend.name} {backend.params['preset']}")
        print(f"bare cv2 DIS calc, 1 thread     : {bare_fps:7.1f} frames/s  ({1000 / bare_fps:6.1f} ms/frame)")
        print(
            f"bevmod flow, 1 worker, 1 thread : {one:7.1f} frames/s  ({1000 / one:6.1f} ms/frame, "
            f"overhead {1000 / one - 1000 / bare_fps:+.1f} ms/frame = {bare_fps / one - 1:+.0%})"
        )
        print(f"bevmod flow, {workers} workers         : {many:7.1f} frames/s  (x{many / one:.2f} of 1 worker)")
        print(f"cached reads, in order          : {cached_reads(folder / 'many.h5', False):7.1f} frames/s")
        print(f"cached reads, shuffled          : {cached_reads(folder / 'many.h5', True):7.1f} frames/s")
        print(f"\ncompression of these fields (float16, one chunk per frame; the cache uses {CHUNK_FILTERS}):")
        print(f"{'filters':28s} {'MiB/frame':>9s} {'ratio':>6s} {'read frames/s':>14s}")
        for name, mib, ratio, fps in compression_table(folder / "many.h5", folder):
            print(f"{name:28s} {mib:9.3f} {ratio:6.2f} {fps:14.1f}")


if __name__ == "__main__":
    sys.exit(main())
