"""Speed of `bevmod synth`: frames per second at full size (1242x375), with and without Velodyne and flow.

    python benchmarks/bench_synth.py              # 1 drive x 10 frames per setting
    python benchmarks/bench_synth.py --frames 30

Each setting writes a whole drive with `bevmod_synth.generate` (one process,
one core: the generator is numpy on one thread), so the figure includes the
scene, the PNG encoding, the tracklets and the OXTS. The per-part table times
the rendering steps alone on the same frames. CPU seconds (process time) are
printed beside wall seconds: on a shared machine they are the fairer figure.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import tempfile
import time
from collections.abc import Iterator
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from bevmod_core.geometry import invert
from bevmod_synth import SynthConfig, generate
from bevmod_synth.calibration import default_calibration
from bevmod_synth.camera import Camera, Rays, render
from bevmod_synth.flow import flow_ground_truth
from bevmod_synth.scene import build_scene
from bevmod_synth.velodyne import Velodyne

SETTINGS = {
    "camera only": {"write_velodyne": False, "write_flow": False},
    "camera + velodyne": {"write_velodyne": True, "write_flow": False},
    "camera + velodyne + flow": {"write_velodyne": True, "write_flow": True},
}


def machine() -> str:
    versions = []
    for name in ("numpy", "opencv-python-headless", "torch"):
        try:
            versions.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            versions.append(f"{name} absent")
    cpus = os.cpu_count()
    return (
        f"{platform.platform()}, {platform.processor() or platform.machine()}, {cpus} CPUs, python {platform.python_version()}, "
        + ", ".join(versions)
    )


def whole_drives(frames: int, seed: int) -> None:
    print(f"\nwhole drives, 1 drive x {frames} frames at 1242x375 (seed {seed}):")
    print(f"{'setting':28s} {'s/frame':>8s} {'frames/s':>9s} {'CPU s/frame':>12s}")
    for name, options in SETTINGS.items():
        with tempfile.TemporaryDirectory() as tmp:
            config = SynthConfig(drives=1, frames=frames, seed=seed, **options)
            start, cpu = time.perf_counter(), time.process_time()
            generate(Path(tmp), config)
            seconds = (time.perf_counter() - start) / frames
            cpu_seconds = (time.process_time() - cpu) / frames
        print(f"{name:28s} {seconds:8.3f} {1 / seconds:9.2f} {cpu_seconds:12.3f}")


def parts(frames: int, seed: int) -> None:
    calib = default_calibration()
    size = (1242, 375)
    camera = Camera(calib.P_cam2(size), size)
    rays = Rays.of(camera)
    scene = build_scene(seed, 1, frames)
    T_imu_cam = invert(calib.T_cam2_imu)
    velodyne = Velodyne(invert(calib.T_velo_imu))
    wall: dict[str, list[float]] = {"camera (ray cast + shading)": [], "velodyne scan": [], "flow ground truth": []}
    cpu: dict[str, list[float]] = {name: [] for name in wall}
    previous = None
    for f in range(frames):
        prims = scene.prims_at(f)
        T_map_cam = scene.T_map_imu[f] @ T_imu_cam
        with _timed(wall, cpu, "camera (ray cast + shading)"):
            shot = render(camera, T_map_cam, prims, scene.ground, scene.lighting, scene.texture_seed, rays)
        with _timed(wall, cpu, "velodyne scan"):
            scan = velodyne.scan(scene.T_map_imu[f], prims, scene.ground, scene.texture_seed, (seed, 1, f))
        if previous is not None:
            with _timed(wall, cpu, "flow ground truth"):
                flow_ground_truth(camera, scene, f, previous, shot, T_imu_cam, rays)
        previous = shot
    print(f"\nparts, median over {frames} frames ({len(scene.traffic.agents)} agents; last scan {len(scan)} points):")
    print(f"{'part':28s} {'s':>8s} {'CPU s':>8s}")
    for name, values in wall.items():
        print(f"{name:28s} {np.median(values):8.3f} {np.median(cpu[name]):8.3f}")


@contextlib.contextmanager
def _timed(wall: dict[str, list[float]], cpu: dict[str, list[float]], name: str) -> Iterator[None]:
    start, cpu_start = time.perf_counter(), time.process_time()
    yield
    wall[name].append(time.perf_counter() - start)
    cpu[name].append(time.process_time() - cpu_start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print("machine:", machine())
    parts(args.frames, args.seed)
    whole_drives(args.frames, args.seed)


if __name__ == "__main__":
    main()
