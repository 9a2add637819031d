"""Speed of `bevmod synth`: whole runs with 1 process and with every usable CPU, with and without Velodyne scans.

    python -m benchmarks.bench_synth                                  # 4 drives x 10 frames at 621x188
    python -m benchmarks.bench_synth --repeat 3                       # the same, 1 and all processes in turn, 3 times
    python -m benchmarks.bench_synth --drives 40 --frames 40 --processes all --settings velodyne

Each run writes its drives with `bevmod_synth.generate` into a fresh folder,
so a figure includes the scene, the PNG encoding, the tracklets, the OXTS and
the start of the worker processes. The rows of one setting run side by side in
one invocation, so their ratio is the speed-up on this machine at this load.
On a shared machine compare ratios, not seconds across invocations: the load
average is printed beside each row, and at the start how much numpy work N
processes get done side by side against 1 at that moment (the most a speed-up
can be there). CPU seconds
(the run and its workers) show what the workers cost beyond one process:
their start-up. The per-part table times the steps of one frame alone, in
this process (median CPU and wall seconds).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import resource
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import machine
from bevmod_core.geometry import invert
from bevmod_core.workers import usable_cpus
from bevmod_synth import SynthConfig, generate, parse_size
from bevmod_synth.calibration import default_calibration
from bevmod_synth.camera import Camera, Rays, render
from bevmod_synth.flow import flow_ground_truth
from bevmod_synth.scene import build_scene
from bevmod_synth.velodyne import Velodyne

SETTINGS = {
    "camera": {"write_velodyne": False},
    "velodyne": {"write_velodyne": True},
    "flow": {"write_velodyne": True, "write_flow": True},
}
LABELS = {"camera": "camera only", "velodyne": "camera + Velodyne", "flow": "camera + Velodyne + flow"}


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def whole_runs(
    drives: int,
    frames: int,
    size: tuple[int, int],
    seed: int,
    settings: list[str],
    processes: list[int],
    repeat: int,
) -> None:
    print(f"\nwhole runs: {drives} drives x {frames} frames at {size[0]}x{size[1]} (seed {seed})")
    print(f"{'setting':26s} {'processes':>9s} {'wall s':>8s} {'s/frame':>8s} {'CPU s':>8s}  load average after")
    for name in settings:
        config = SynthConfig(drives=drives, frames=frames, seed=seed, image_size=size, **SETTINGS[name])
        seconds: dict[int, list[float]] = {}
        for _ in range(repeat):  # the process counts in turn, so that a change of load falls on all of them
            for workers in processes:
                with tempfile.TemporaryDirectory() as tmp:
                    start, cpu_start = time.perf_counter(), _cpu_seconds()
                    summary = generate(Path(tmp), config, workers=workers)
                    took = time.perf_counter() - start
                    cpu = _cpu_seconds() - cpu_start
                seconds.setdefault(summary.workers, []).append(took)
                print(
                    f"{LABELS[name]:26s} {summary.workers:9d} {took:8.1f} {took / (drives * frames):8.3f} {cpu:8.1f}"
                    f"  {load()}",
                    flush=True,
                )
        if 1 in seconds and len(seconds) > 1:
            most = max(seconds)
            ratio = float(np.median(seconds[1]) / np.median(seconds[most]))
            of = f" (medians of {repeat})" if repeat > 1 else ""
            print(f"{'':26s} speed-up with {most} processes: {ratio:.2f}x{of}", flush=True)


def capacity(processes: list[int], seconds: float = 3.0) -> str:
    """How much numpy work (texture noise) N processes get done side by side, against 1: the most a speed-up can be.

    CPU seconds alone would not say it: two virtual CPUs may be two halves of one core, or shared with other
    jobs, and then two busy processes each run slower.
    """
    context = multiprocessing.get_context("spawn")
    work = {}
    for n in sorted({1, *processes}):
        results = context.Queue()
        busy = [context.Process(target=_noise_loop, args=(seconds, results)) for _ in range(n)]
        for process in busy:
            process.start()
        work[n] = sum(results.get() for _ in busy)
        for process in busy:
            process.join()
    return ", ".join(f"{n} process{'es' if n > 1 else ''} {work[n] / work[1]:.2f}x" for n in sorted(work))


def _noise_loop(seconds: float, results: Any) -> None:
    from bevmod_synth.textures import noise

    x = np.random.default_rng(0).uniform(-50, 50, (2, 100_000))
    start, rounds = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        noise(x[0], x[1], 0.6, 1)
        rounds += 1
    results.put(rounds / (time.perf_counter() - start))


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (the workers, once the run has joined them)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def parts(frames: int, size: tuple[int, int], seed: int) -> None:
    calib = default_calibration()
    camera = Camera(calib.P_cam2(size), size)
    rays = Rays.of(camera)
    scene = build_scene(seed, 1, frames)
    T_imu_cam = invert(calib.T_cam2_imu)
    velodyne = Velodyne(invert(calib.T_velo_imu))
    names = ("camera (ray cast + shading)", "Velodyne scan", "flow ground truth")
    wall: dict[str, list[float]] = {name: [] for name in names}
    cpu: dict[str, list[float]] = {name: [] for name in names}
    previous = None
    for f in range(frames):
        prims = scene.prims_at(f)
        T_map_cam = scene.T_map_imu[f] @ T_imu_cam
        with _timed(wall, cpu, names[0]):
            shot = render(camera, T_map_cam, prims, scene.ground, scene.lighting, scene.texture_seed, rays)
        with _timed(wall, cpu, names[1]):
            scan = velodyne.scan(scene.T_map_imu[f], prims, scene.ground, scene.texture_seed, (seed, 1, f))
        if previous is not None:
            with _timed(wall, cpu, names[2]):
                flow_ground_truth(camera, scene, f, previous, shot, T_imu_cam, rays)
        previous = shot
    print(
        f"\nparts of one frame at {size[0]}x{size[1]}, median over {frames} frames of drive 1"
        f" ({len(scene.traffic.agents)} agents; last scan {len(scan)} points):"
    )
    print(f"{'part':28s} {'wall s':>8s} {'CPU s':>8s}")
    for name in names:
        print(f"{name:28s} {np.median(wall[name]):8.3f} {np.median(cpu[name]):8.3f}")


@contextlib.contextmanager
def _timed(wall: dict[str, list[float]], cpu: dict[str, list[float]], name: str) -> Iterator[None]:
    start, cpu_start = time.perf_counter(), time.process_time()
    yield
    wall[name].append(time.perf_counter() - start)
    cpu[name].append(time.process_time() - cpu_start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=4)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--size", default="621x188", help="image size WIDTHxHEIGHT")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--settings", default="camera,velodyne", help=f"comma-separated, of {', '.join(SETTINGS)} (flow adds the flow)"
    )
    parser.add_argument("--processes", default="1,all", help="comma-separated process counts; 'all' = usable CPUs")
    parser.add_argument("--repeat", type=int, default=1, help="run the process counts in turn this many times")
    parser.add_argument("--no-parts", action="store_true", help="skip the per-part table")
    args = parser.parse_args()
    size = parse_size(args.size)
    processes = [usable_cpus() if p == "all" else int(p) for p in args.processes.split(",")]
    print("machine:", machine())
    print("load average at the start:", load())
    print("work the machine does side by side now (numpy texture noise, against 1 process):", capacity(processes))
    if not args.no_parts:
        parts(args.frames, size, args.seed)
    whole_runs(args.drives, args.frames, size, args.seed, args.settings.split(","), processes, args.repeat)
    print("\nload average at the end:", load())


if __name__ == "__main__":
    main()
