"""Speed of `bevmod flow` against the bare OpenCV call at the same number of processes, of shards and their
merge, of verified cache reads, and of the cache's compression (size against read speed).

    python -m benchmarks.bench_flow                      # 4 synthetic drives x 61 frames at 1242x375
    python -m benchmarks.bench_flow --labels labels.mcap # your own labels MCAP

The bare call is `cv2.DISOpticalFlow.calc` on grey frames decoded beforehand,
one OpenCV thread per process, the pairs split over N processes that start
together; the stage with N workers is `flow_cache(..., workers=N)`, timed
from the first part written to the last (the rate while the workers run:
decoding, flow, float16, parts), and from call to return (adding the fixed
costs: opening the labels, starting worker processes, the merge). Bare and stage are run
in turns, ``--rounds`` times, and the median of each is compared, so that
other load on a shared machine blurs both alike; the load average is printed
beside every figure.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import resource
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from benchmarks.common import machine
from bevmod_core.flowcache import CHUNK_FILTERS, FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig, Shard, flow_cache
from bevmod_flow.compute import _start_worker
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


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def synthetic_labels(folder: Path, drives: int, frames: int) -> Path:
    """Label `drives` synthetic drives of `frames` frames at 1242x375."""
    from bevmod_label import label_kitti
    from bevmod_synth import SynthConfig, generate

    root = folder / "kitti"
    generate(root, SynthConfig(drives=drives, frames=frames, write_velodyne=False))
    labels = folder / "labels.mcap"
    label_kitti(root, labels, workers=default_workers())
    return labels


def _pairs(labels: Path) -> list[tuple[str, int]]:
    with LabelsReader(labels) as reader:
        return [(drive, frame) for drive, frames in flow_frames(reader.frames).items() for frame in frames]


def _bare_process(labels: Path, config: FlowConfig, pairs: list[tuple[str, int]], start: Any, times: Any) -> None:
    """Decode this share of the pairs to grey, wait for the others, then time the DIS calls alone."""
    cv2.setNumThreads(1)
    dis = config.make_backend().opencv  # type: ignore[attr-defined]
    with LabelsReader(labels) as reader:
        grey = [
            tuple(cv2.cvtColor(reader.image(drive, f), cv2.COLOR_RGB2GRAY) for f in (frame - 1, frame))
            for drive, frame in pairs
        ]
    start.wait()
    began, cpu = time.perf_counter(), time.process_time()
    for a, b in grey:
        dis.calc(a, b, None)
    times.put((began, time.perf_counter(), time.process_time() - cpu))


def bare(labels: Path, config: FlowConfig, processes: int) -> tuple[float, float]:
    """Wall and CPU seconds of the bare DIS calls over every pair, split over ``processes`` that start together."""
    pairs = _pairs(labels)
    context = multiprocessing.get_context("spawn")
    start, times = context.Barrier(processes), context.Queue()
    shares = [pairs[i::processes] for i in range(processes)]
    children = [context.Process(target=_bare_process, args=(labels, config, share, start, times)) for share in shares]
    for child in children:
        child.start()
    spans = [times.get() for _ in children]
    for child in children:
        child.join()
    return max(end for _, end, _ in spans) - min(began for began, _, _ in spans), sum(cpu for _, _, cpu in spans)


class Timeline:
    """A progress that notes when each part is written and when the merge starts and ends."""

    def __init__(self) -> None:
        self.marks: list[tuple[float, str, int]] = []

    def start(self, key: str, description: str, total: int) -> None:
        self.marks.append((time.perf_counter(), f"start {key}", 0))

    def advance(self, key: str, steps: int = 1) -> None:
        self.marks.append((time.perf_counter(), key, steps))

    def log(self, message: str) -> None:
        pass

    def steady(self, workers: int) -> tuple[float, int]:
        """(seconds, frames) from the end of the first wave of parts (one per worker) to the last part: the rate
        once the workers run, without starting them or merging."""
        parts = [(t, n) for t, key, n in self.marks if key == "flow" and n]
        if len(parts) <= workers:
            raise SystemExit(f"too few parts ({len(parts)}) to time {workers} workers: give more --frames or --drives")
        return parts[-1][0] - parts[workers - 1][0], sum(n for _, n in parts[workers:])


def stage(labels: Path, out: Path, config: FlowConfig, workers: int, **options: Any) -> tuple[float, Timeline, float]:
    """Wall seconds of one stage run from call to return, its timeline, and its CPU seconds (with its workers')."""
    if not options.get("merge_only"):
        out.unlink(missing_ok=True)
    timeline = Timeline()
    began, cpu, children = time.perf_counter(), time.process_time(), _children_cpu()
    flow_cache(labels, out, config, workers=workers, progress=timeline, **options)
    return time.perf_counter() - began, timeline, time.process_time() - cpu + _children_cpu() - children


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def pool_start(labels: Path, config: FlowConfig, workers: int) -> float:
    """Seconds to spawn the stage's worker processes and make each open its source and backend."""
    began = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    initargs = (partial(LabelsReader, labels), config)
    with ProcessPoolExecutor(workers, context, initializer=_start_worker, initargs=initargs) as pool:
        list(pool.map(abs, range(workers)))
    return time.perf_counter() - began


def reads(path: Path, verified: bool) -> float:
    """CPU ms per field, shuffled order: through `FlowCacheReader.flow` (CRC and finiteness checked) or plain h5py."""
    with FlowCacheReader(path) as cache:
        keys = cache.frames()
    random.Random(0).shuffle(keys)
    if verified:
        with FlowCacheReader(path) as cache:
            began = time.process_time()
            for key in keys:
                cache.flow(*key)
    else:
        with h5py.File(path, "r") as f:
            rows = {(drive, int(frame)): row for drive in f for row, frame in enumerate(f[drive]["frame"][:])}
            began = time.process_time()
            for drive, frame in keys:
                f[drive]["flow"][rows[(drive, frame)]].astype(np.float32)
    return 1000 * (time.process_time() - began) / len(keys)


def steps(labels: Path, config: FlowConfig, count: int = 30) -> list[tuple[str, float]]:
    """CPU ms per frame of each step the stage does for a frame, one after the other in this thread."""
    import hashlib
    import zlib

    from bevmod_core.flowcache import all_finite, to_float16
    from bevmod_flow.backends import prepare_frame

    backend = config.make_backend()
    keys = _pairs(labels)[:count]
    rows: list[tuple[str, float]] = []

    def timed(name: str, work: Any) -> Any:
        began = time.process_time()
        out = [work(item) for item in items]
        rows.append((name, 1000 * (time.process_time() - began) / len(items)))
        return out

    with LabelsReader(labels) as reader:
        items = keys
        rgb = timed("decode (labels MCAP payload, PNG, BGR to RGB)", lambda key: reader.image(*key))
    items = rgb
    grey = timed("grey, once per frame (`prepare`)", lambda image: prepare_frame(backend, image, config.scale))
    items = list(zip([grey[0], *grey[:-1]], grey, strict=True))
    fields = timed("DIS (the bare call)", lambda pair: backend(*pair))
    items = fields
    half = timed("float16", to_float16)
    items = half
    timed("finiteness check", all_finite)
    timed("CRC-32", lambda h: zlib.crc32(h.data))
    timed("SHA-256 of the part", lambda h: hashlib.sha256(h.data).digest())
    return rows


def compression_table(cache_path: Path, folder: Path) -> list[tuple[str, float, float, float, float]]:
    """(filters, MiB per frame, stored fraction, CPU ms per write, CPU ms per read) of the cache's fields."""
    with FlowCacheReader(cache_path) as cache:
        fields = [cache.flow(*key).astype(np.float16) for key in cache.frames()]
    rows = []
    for name, filters in COMPRESSIONS.items():
        path = folder / "compression.h5"
        with h5py.File(path, "w") as f:
            began = time.process_time()
            data = f.create_dataset(
                "flow", shape=(len(fields), *fields[0].shape), dtype=np.float16, chunks=(1, *fields[0].shape), **filters
            )
            for row, field in enumerate(fields):
                data[row] = field
        write = time.process_time() - began
        size = path.stat().st_size
        with h5py.File(path, "r", rdcc_nbytes=0) as f:  # no chunk cache: each read decodes
            began = time.process_time()
            for row in range(len(fields)):
                f["flow"][row].astype(np.float32)
            read = time.process_time() - began
        raw = sum(field.nbytes for field in fields)
        n = len(fields)
        rows.append((name, size / n / 2**20, size / raw, 1000 * write / n, 1000 * read / n))
        path.unlink()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=Path, help="a labels MCAP (default: synthetic drives made here)")
    parser.add_argument("--drives", type=int, default=4)
    parser.add_argument("--frames", type=int, default=61, help="frames per synthetic drive")
    parser.add_argument("--preset", default=None, help="DIS preset (default: the default preset)")
    parser.add_argument("--rounds", type=int, default=3, help="turns of bare and stage runs; medians are compared")
    parser.add_argument("--no-compression", action="store_true", help="skip the compression table")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print(f"at start: {load()}")
    config = FlowConfig(preset=args.preset)
    cv2.setNumThreads(1)
    counts = sorted({1, min(2, default_workers()), default_workers()})
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        labels = args.labels or synthetic_labels(folder, args.drives, args.frames)
        pairs = len(_pairs(labels))
        with LabelsReader(labels) as reader:
            height, width = reader.image(*_pairs(labels)[0]).shape[:2]
        backend = config.make_backend()
        print(f"frames: {pairs} pairs at {width}x{height}, {backend.name} {backend.params['preset']}, {load()}")
        times: dict[tuple[str, int], list[float]] = {}
        for round_ in range(args.rounds):
            for n in counts:
                wall, cpu = bare(labels, config, n)
                times.setdefault(("bare", n), []).append(wall)
                times.setdefault(("bare cpu", n), []).append(cpu)
                wall, timeline, cpu = stage(labels, folder / "flow.h5", config, n)
                seconds, frames = timeline.steady(n)
                times.setdefault(("stage", n), []).append(wall)
                times.setdefault(("stage cpu", n), []).append(cpu)
                times.setdefault(("steady", n), []).append(seconds / frames * pairs)  # as if for every pair
            print(f"round {round_ + 1} of {args.rounds} done, {load()}")
        print(
            "\n| processes | bare DIS frames/s | bevmod flow frames/s, steady (first part to last) | stage / bare |"
            " bevmod flow frames/s, call to return | stage / bare | CPU ms per frame, bare / stage | load |"
            "\n|---|---|---|---|---|---|---|---|"
        )
        for n in counts:
            b, s = statistics.median(times[("bare", n)]), statistics.median(times[("stage", n)])
            steady = statistics.median(times[("steady", n)])
            cpu_bare, cpu_stage = (1000 * statistics.median(times[(k, n)]) / pairs for k in ("bare cpu", "stage cpu"))
            print(
                f"| {n} | {pairs / b:.2f} | {pairs / steady:.2f} | {steady / b:.3f}x | {pairs / s:.2f} | {s / b:.3f}x"
                f" | {cpu_bare:.1f} / {cpu_stage:.1f} ({cpu_stage / cpu_bare:.2f}x) | {load()} |"
            )
        for n in counts[1:]:
            print(
                f"starting {n} worker processes (part of the call-to-return time): {pool_start(labels, config, n):.2f} s"
            )

        # Shards: two shards one after the other here (side by side on two machines), then the merge on its own.
        out = folder / "sharded.h5"
        n = counts[-1]
        shard_s = sum(stage(labels, out, config, n, shard=Shard(k, 2))[0] for k in (1, 2))
        merge_s, timeline, _ = stage(labels, out, config, n, merge_only=True)
        merging = [t for t, key, _ in timeline.marks if key in ("start merge", "merge")]
        print(
            f"\nshards 1/2 and 2/2 one after the other, {n} workers each: {pairs / shard_s:.2f} frames/s; the merge run:"
            f" {1000 * merge_s / pairs:.1f} ms per frame, of which {1000 * (merging[-1] - merging[0]) / pairs:.1f} copying"
            f" (the rest: opening the labels, verifying the parts' SHA-256), {load()}"
        )

        print("\nwhere a frame's CPU goes (one thread, in turn): " + "; ".join(
            f"{name} {ms:.1f} ms" for name, ms in steps(labels, config)) + f", {load()}")  # fmt: skip

        cache = folder / "flow.h5"
        plain, checked = reads(cache, verified=False), reads(cache, verified=True)
        print(
            f"cached reads, shuffled: plain h5py + astype {plain:.2f} CPU ms per field; FlowCacheReader.flow (CRC-32 +"
            f" finiteness checked) {checked:.2f} ms ({checked / plain:.2f}x), {load()}"
        )
        if not args.no_compression:
            print(
                f"\nstoring these fields (float16, a chunk per frame; the cache uses {CHUNK_FILTERS or 'no filter'}):"
            )
            print("| filters | MiB per frame | stored | CPU ms per write | CPU ms per read |\n|---|---|---|---|---|")
            for name, mib, stored, write_ms, read_ms in compression_table(cache, folder):
                print(f"| {name} | {mib:.3f} | {stored:.0%} | {write_ms:.1f} | {read_ms:.1f} |")
        print(f"at end: {load()}")


if __name__ == "__main__":
    main()
