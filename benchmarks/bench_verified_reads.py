"""What checking every read costs: training's sample preparation with this tree's readers against an earlier tree's.

    python -m benchmarks.bench_verified_reads --before REV [--rounds 5] [--out docs/results/reliability.json]

Training reads each sample once, from the labels MCAP and the flow cache
(`bevmod_train.data.prepare`: two decoded frames' worth of chunks, a BEV grid,
a depth map, a flow field), and keeps it in memory for every epoch; this
times that reading, in samples per second. It makes one labels MCAP and one
flow cache of synthetic drives at KITTI's image size with this tree, then
prepares their samples in turns with this tree's code (every chunk checked
against its CRC, every message against its index, every field against its
CRC) and with the code of ``REV`` checked out in a temporary git worktree
(run from its own source folders), in one process per turn, so that both
read the same files on the same machine at the same time. Prints the machine
and writes the JSON result.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("core", "synth", "label", "flow", "model", "train", "eval", "pipeline")


def prepare_rates(labels: Path, flow: Path, repeats: int) -> tuple[float, float]:
    """Samples per second of `prepare` (in this process, no loader workers), the best of ``repeats``: per second
    of wall-clock time, and per second of this process's CPU time (which others' work on a shared machine
    disturbs less)."""
    from bevmod_core.flowcache import FlowCacheReader
    from bevmod_core.labels import LabelsReader
    from bevmod_core.progress import NullProgress
    from bevmod_core.samples import usable_samples
    from bevmod_train.config import preset
    from bevmod_train.data import prepare

    config = preset("tiny", workers=0)
    wall, cpu = 0.0, 0.0
    for _ in range(repeats):
        with LabelsReader(labels) as reader, FlowCacheReader(flow) as cache:
            samples = usable_samples(reader, cache)
            started, started_cpu = time.perf_counter(), time.process_time()
            prepare(reader, cache, samples, config, NullProgress(), "train")
            wall = max(wall, len(samples) / (time.perf_counter() - started))
            cpu = max(cpu, len(samples) / (time.process_time() - started_cpu))
    return wall, cpu


def cpu_flags() -> str:
    """The vector extensions the CPU has, among those numpy, OpenCV and zstd use."""
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        return "flags unknown"
    wanted = ("sse4_2", "avx", "avx2", "avx512f", "avx512bw", "avx512_bf16", "f16c", "fma", "pclmulqdq")
    return "flags " + " ".join(flag for flag in wanted if flag in flags.split())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--before", required=True, help="the git revision to compare with")
    parser.add_argument("--rounds", type=int, default=5, help="turns of each tree")
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "reliability.json")
    parser.add_argument("--measure", nargs=2, type=Path, help=argparse.SUPPRESS)  # one turn: LABELS FLOW
    args = parser.parse_args()
    if args.measure:
        print(*prepare_rates(*args.measure, repeats=2))
        return

    from benchmarks.common import machine
    from bevmod_core import __version__
    from bevmod_flow import FlowConfig, flow_cache
    from bevmod_label import label_kitti
    from bevmod_synth import SynthConfig, generate

    work = Path(tempfile.mkdtemp(prefix="bevmod-bench-verified-"))
    before_tree = work / "before"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(before_tree), args.before],
                   check=True, capture_output=True)  # fmt: skip
    try:
        generate(work / "kitti", SynthConfig(drives=args.drives, frames=args.frames), workers=1)
        label_kitti(work / "kitti", work / "labels.mcap", workers=1)
        flow_cache(work / "labels.mcap", work / "flow.h5", FlowConfig(), workers=1)
        trees = {"before": before_tree, "after": ROOT}
        rates: dict[str, list[float]] = {name: [] for name in trees}
        cpu_rates: dict[str, list[float]] = {name: [] for name in trees}
        for _ in range(args.rounds):
            for name, tree in trees.items():
                paths = os.pathsep.join(str(tree / "packages" / p / "src") for p in PACKAGES)
                env = {**os.environ, "PYTHONPATH": paths, "OMP_NUM_THREADS": "1"}
                turn = subprocess.run(
                    [sys.executable, __file__, "--before", args.before, "--measure", str(work / "labels.mcap"),
                     str(work / "flow.h5")],
                    env=env, capture_output=True, text=True, check=True, cwd=tree,
                )  # fmt: skip
                wall, cpu = map(float, turn.stdout.split()[-2:])
                rates[name].append(wall)
                cpu_rates[name].append(cpu)
                print(f"  {name}: {wall:.1f} samples/s, {cpu:.1f} per CPU second", flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(before_tree)], check=False)
    medians = {name: statistics.median(values) for name, values in rates.items()}
    cpu_medians = {name: statistics.median(values) for name, values in cpu_rates.items()}
    study_running = subprocess.run(["pgrep", "-f", "repro-venv"], capture_output=True).returncode == 0
    result = {
        "benchmark": "benchmarks/bench_verified_reads.py",
        "version": __version__,
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{machine()} | {cpu_flags()}",
        "another_study_running_at_nice_19": study_running,
        "before": args.before,
        "workload": f"{args.drives} synthetic drives x {args.frames} frames at 1242x375, tiny preset, "
        "bevmod_train.data.prepare in one process (no loader workers), best of two per turn",
        "rounds": args.rounds,
        "samples_per_second": rates,
        "median_samples_per_second": medians,
        "cost_percent": round(100 * (1 - medians["after"] / medians["before"]), 1),
        "samples_per_cpu_second": cpu_rates,
        "median_samples_per_cpu_second": cpu_medians,
        "cpu_cost_percent": round(100 * (1 - cpu_medians["after"] / cpu_medians["before"]), 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(result["machine"])
    print(f"before {medians['before']:.1f}, after {medians['after']:.1f} samples/s: {result['cost_percent']} % slower")
    print(f"per CPU second: before {cpu_medians['before']:.1f}, after {cpu_medians['after']:.1f}: "
          f"{result['cpu_cost_percent']} % more CPU")  # fmt: skip
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
