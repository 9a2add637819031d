"""Speed of `bevmod flow`: the stage against the bare OpenCV call on the same frames, reading the cache,
and the cache's compression (size against read speed).

    python benchmarks/bench_flow.py                      # synthetic drives at 1242x375 (bevmod synth, then bevmod label)
    python benchmarks/bench_flow.py --labels labels.mcap # your own labels MCAP

The bare call is `cv2.DISOpticalFlow.calc` on grey frames already decoded in
memory, one OpenCV thread; the stage with one worker runs in this process
with one OpenCV thread too, so the difference in CPU time is the stage's
overhead (decoding the frames from the MCAP, grey conversion, float16, the
part files and the final merge). Frames per second are wall time, which
other load on the machine blurs; CPU times are of this process.
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import resource
import tempfile
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from bevmod_core.flowcache import CHUNK_FILTERS, FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig, flow_cache
from bevmod_flow.plan import default_workers, flow_frames

COMPRESSIONS: dict[str, dict[str, Any]] = {
    "none": {},
    "lzf": {"compression": "lzf"},
    "shuffle+lzf": {"compression": "lzf", "shuffle": True},
    "gzip 1": {"compression": "gzip", "compression_opts": 1},
    "shuffle+gzip 1": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
    "shuffle+gzip 4": {"compression": "gzip", "compression_opts": 4, "shuffle": True},
    "shuffle+gzip 9": {"compression": "gzip", "compression_opts": 9, "shuffle": True},
    "shuffle+gzip 4+fletcher32": {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True},
    "fletcher32": {"fletcher32": True},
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
    from bevmod_synth import SynthConfig, generate

    root = folder / "kitti"
    generate(root, SynthConfig(drives=drives, frames=frames, write_velodyne=False))
    labels = folder / "labels.mcap"
    label_kitti(root, labels, workers=default_workers())
    return labels


class Clock:
    """Wall time, and CPU time of this process and of its finished children, over a block
    (CPU time is what other load on a shared machine does not blur)."""

    def __enter__(self) -> Clock:
        self.wall, self.cpu, self.children = time.perf_counter(), time.process_time(), _children_cpu()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu
        self.children = _children_cpu() - self.children


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def bare_opencv(labels: Path, config: FlowConfig) -> tuple[Clock, int, tuple[int, int]]:
    """The configured cv2 DIS call alone, on grey frames decoded beforehand."""
    backend = config.make_backend()
    with LabelsReader(labels) as reader:
        pairs = [
            (reader.image(drive, frame - 1), reader.image(drive, frame))
            for drive, frames in flow_frames(reader.frames).items()
            for frame in frames
        ]
    grey = [(cv2.cvtColor(a, cv2.COLOR_RGB2GRAY), cv2.cvtColor(b, cv2.COLOR_RGB2GRAY)) for a, b in pairs]
    dis = backend.opencv  # type: ignore[attr-defined]
    with Clock() as clock:
        for a, b in grey:
            dis.calc(a, b, None)
    height, width = pairs[0][0].shape[:2]
    return clock, len(grey), (width, height)


def stage(labels: Path, out: Path, config: FlowConfig, workers: int) -> Clock:
    out.unlink(missing_ok=True)
    with Clock() as clock:
        flow_cache(labels, out, config, workers=workers)
    return clock


def cached_reads(path: Path, shuffled: bool) -> Clock:
    with FlowCacheReader(path) as cache:
        keys = cache.frames()
        if shuffled:
            random.Random(0).shuffle(keys)
        with Clock() as clock:
            for key in keys:
                cache.flow(*key)
        return clock


def compression_table(cache_path: Path, folder: Path) -> list[tuple[str, float, float, float, float]]:
    """(filters, MiB per frame, stored fraction, CPU ms per write, CPU ms per read) of the cache's fields."""
    with FlowCacheReader(cache_path) as cache:
        fields = [cache.flow(*key).astype(np.float16) for key in cache.frames()]
    rows = []
    for name, filters in COMPRESSIONS.items():
        path = folder / "compression.h5"
        with h5py.File(path, "w") as f, Clock() as write:
            data = f.create_dataset(
                "flow", shape=(len(fields), *fields[0].shape), dtype=np.float16, chunks=(1, *fields[0].shape), **filters
            )
            for row, field in enumerate(fields):
                data[row] = field
        size = path.stat().st_size
        with h5py.File(path, "r", rdcc_nbytes=0) as f, Clock() as read:  # no chunk cache: each read decodes
            for row in range(len(fields)):
                f["flow"][row].astype(np.float32)
        raw = sum(field.nbytes for field in fields)
        n = len(fields)
        rows.append((name, size / n / 2**20, size / raw, 1000 * write.cpu / n, 1000 * read.cpu / n))
        path.unlink()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=Path, help="a labels MCAP (default: synthetic drives made here)")
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=16, help="frames per synthetic drive")
    parser.add_argument("--preset", default=None, help="DIS preset (default: the default preset)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    config = FlowConfig(preset=args.preset)
    workers = default_workers()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        labels = args.labels or synthetic_labels(folder, args.drives, args.frames)
        cv2.setNumThreads(1)
        bare, pairs, (width, height) = bare_opencv(labels, config)
        one = stage(labels, folder / "one.h5", config, workers=1)
        many = stage(labels, folder / "many.h5", config, workers=workers)
        backend = config.make_backend()
        bare_ms, one_ms = 1000 * bare.cpu / pairs, 1000 * one.cpu / pairs
        print(f"frames: {pairs} pairs at {width}x{height}, {backend.name} {backend.params['preset']}")
        print(f"bare cv2 DIS calc, 1 thread      : {pairs / bare.wall:6.1f} frames/s, CPU {bare_ms:6.1f} ms/frame")
        print(
            f"bevmod flow, 1 worker, 1 thread  : {pairs / one.wall:6.1f} frames/s, CPU {one_ms:6.1f} ms/frame"
            f" (overhead {one_ms - bare_ms:+.1f} ms = {one_ms / bare_ms - 1:+.0%}: decoding, writing, merging)"
        )
        many_cpu = many.cpu + many.children
        print(
            f"bevmod flow, {workers} worker processes: {pairs / many.wall:6.1f} frames/s, CPU"
            f" {1000 * many_cpu / pairs:6.1f} ms/frame (parent and workers; {many_cpu - one.cpu:+.1f} s in all against"
            " 1 worker: starting the processes, moving the fields)"
        )
        for shuffled in (False, True):
            read = cached_reads(folder / "many.h5", shuffled)
            order = "shuffled" if shuffled else "in order"
            print(
                f"cached reads, {order:8s}           : {pairs / read.wall:6.1f} frames/s, CPU {1000 * read.cpu / pairs:6.1f} ms/frame"
            )
        print(f"\nstoring these fields (float16, a chunk per frame; the cache uses {CHUNK_FILTERS or 'no filter'}):")
        print("| filters | MiB per frame | stored | CPU ms per write | CPU ms per read |\n|---|---|---|---|---|")
        for name, mib, stored, write_ms, read_ms in compression_table(folder / "many.h5", folder):
            print(f"| {name} | {mib:.3f} | {stored:.0%} | {write_ms:.1f} | {read_ms:.1f} |")


if __name__ == "__main__":
    main()
