"""The flow stage of two source trees side by side, with the bare DIS call, in turns: did a change make it faster,
and are its fields the same?

    git worktree add /tmp/before 262cd6e
    python -m benchmarks.bench_flow_versions LABELS.mcap --before /tmp/before --rounds 2 --workers 1,2

Each stage runs in a subprocess with ``PYTHONPATH`` at the tree's ``packages/flow/src`` and
``packages/core/src`` (``--before``) or this checkout's, timing only its `flow_cache` call (wall, and CPU with
its workers'); the fields of the two caches are compared at the end. The load average is printed with each run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parents[1]


def _child(labels: Path, out: Path, workers: int) -> None:
    """In the subprocess: one timed stage run, then its fields as .npz beside the cache."""
    from bevmod_core.flowcache import FlowCacheReader
    from bevmod_flow import flow_cache

    def children() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    cv2.setNumThreads(1)
    out.unlink(missing_ok=True)
    began, cpu, kids = time.perf_counter(), time.process_time(), children()
    flow_cache(labels, out, workers=workers)
    timing = {"wall": time.perf_counter() - began, "cpu": time.process_time() - cpu + children() - kids}
    with FlowCacheReader(out) as cache:
        np.savez(str(out) + ".npz", **{f"{d}:{f}": cache.flow(d, f) for d, f in cache.frames()})
    print(json.dumps(timing))


def _stage(tree: Path, labels: Path, out: Path, workers: int) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": f"{tree / 'packages/flow/src'}:{tree / 'packages/core/src'}"}
    command = [sys.executable, __file__, "--child", str(labels), str(out), str(workers)]
    result = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    timing = json.loads(result.stdout.strip().splitlines()[-1])
    return timing["wall"], timing["cpu"]


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        _child(Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4]))
        return
    # Only here, not in the child, which imports the other tree's bevmod_flow.
    from benchmarks.bench_flow import _pairs, bare, load
    from benchmarks.common import machine
    from bevmod_flow import FlowConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("labels", type=Path)
    parser.add_argument("--before", type=Path, required=True, help="the other source tree (e.g. a git worktree)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    args = parser.parse_args()
    print(f"machine: {machine()}\nat start: {load()}")
    cv2.setNumThreads(1)
    counts = [int(n) for n in args.workers.split(",")]
    pairs = len(_pairs(args.labels))
    trees = {"before": args.before.resolve(), "now": HERE}
    times: dict[tuple[str, int], list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for round_ in range(args.rounds):
            for n in counts:
                times.setdefault(("bare", n), []).append(bare(args.labels, FlowConfig(), n))
                for name, tree in trees.items():
                    times.setdefault((name, n), []).append(_stage(tree, args.labels, Path(tmp) / f"{name}.h5", n))
                walls = ", ".join(f"{k} {times[(k, n)][-1][0]:.2f} s" for k in ("bare", *trees))
                print(f"round {round_ + 1}, {n} processes: {walls}, {load()}")
        for n in counts:
            bare_wall, bare_cpu = (statistics.median(t[i] for t in times[("bare", n)]) for i in (0, 1))
            for name in trees:
                wall, cpu = (statistics.median(t[i] for t in times[(name, n)]) for i in (0, 1))
                print(
                    f"{n} processes, {name}: {pairs / wall:.2f} frames/s against bare {pairs / bare_wall:.2f}"
                    f" ({wall / bare_wall:.3f}x); CPU {1000 * cpu / pairs:.1f} ms per frame against"
                    f" {1000 * bare_cpu / pairs:.1f} ({cpu / bare_cpu:.2f}x)"
                )
        before, now = (np.load(Path(tmp) / f"{name}.h5.npz") for name in trees)
        same = sorted(before.files) == sorted(now.files) and all(
            np.array_equal(before[k], now[k]) for k in before.files
        )
        print(f"fields of the last runs: {len(now.files)}, {'identical' if same else 'DIFFERENT'}; at end: {load()}")


if __name__ == "__main__":
    main()
