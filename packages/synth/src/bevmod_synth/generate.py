"""`generate`: write synthetic drives in the exact KITTI raw layout, each with a ground-truth sidecar.

Each drive is written into a hidden ``.<name>.partial`` folder and renamed
into place when complete, with its ``ground_truth.json``, so an interrupted
run leaves no drive that a reader would take for a whole one. A rerun finishes
the job: it removes what a killed run left half-written, keeps the drives
already written with the same configuration (their sidecar records it) and
writes the others. Drives are written side by side in worker processes; each
is decided by (seed, drive number) alone, so the bytes do not depend on the
number of workers. One run at a time writes into an output folder.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bevmod_core.atomic import exclusive_lock, output_errors
from bevmod_core.errors import ConfigError, InputError
from bevmod_core.geometry import invert
from bevmod_core.kitti.calib import Calibration
from bevmod_core.kitti.oxts import format_timestamp_ns
from bevmod_core.pool import Jobs, run_jobs
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, versions
from bevmod_core.workers import usable_cpus
from bevmod_synth.calibration import write_calibration
from bevmod_synth.camera import Camera, Rays, render, sensor_noise
from bevmod_synth.config import DATE, SynthConfig
from bevmod_synth.ego import T_world_imu, format_packet
from bevmod_synth.flow import flow_ground_truth, write_flo, write_valid
from bevmod_synth.scene import DriveScene, build_scene
from bevmod_synth.tracklets import Annotation, T_velo_map, Visibility, annotate, write_tracklets
from bevmod_synth.velodyne import Velodyne

GROUND_TRUTH = "ground_truth.json"
GROUND_TRUTH_FORMAT = "bevmod.synth.ground_truth/1"
LOCK = ".bevmod-synth.lock"  # in the output folder: held while a run writes there
SHAPING_VERSIONS = ("bevmod-synth", "numpy", "opencv-python-headless")  # what the bytes of a drive depend on

OXTS_DATAFORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


@dataclass(frozen=True)
class DriveSummary:
    name: str
    path: Path
    frames: int
    tracklets: dict[str, int]  # class -> count
    moving_tracklets: int
    seconds: float
    kept: bool = False  # written by an earlier run with the same configuration, left as it was


@dataclass(frozen=True)
class SynthSummary:
    root: Path
    drives: list[DriveSummary]
    workers: int = 1

    @property
    def written(self) -> list[DriveSummary]:
        return [d for d in self.drives if not d.kept]

    @property
    def kept(self) -> list[DriveSummary]:
        return [d for d in self.drives if d.kept]


def drive_name(number: int) -> str:
    return f"{DATE}_drive_{number:04d}_sync"


def generate(
    out_root: Path,
    config: SynthConfig,
    progress: Progress | None = None,
    overwrite: bool = False,
    workers: int | None = None,
) -> SynthSummary:
    """Write (or finish writing) ``config.drives`` drives under ``out_root/<date>/`` with the date's calibration.

    A drive already there is kept when it was made with this configuration, and refused (a `InputError`) when
    it was made otherwise or not by bevmod synth, unless ``overwrite`` (then every drive is written anew).
    ``workers`` processes write drives side by side; None or 0 is one per usable CPU.
    """
    if workers is not None and workers < 0:
        raise ConfigError(f"workers must be >= 0 (0: one per usable CPU), got {workers}")
    progress = progress or NullProgress()
    out_root = Path(out_root)
    date_dir = out_root / DATE
    if date_dir.exists() and not date_dir.is_dir():
        raise InputError("exists and is not a folder", date_dir)
    with exclusive_lock(out_root / LOCK, "synth", out_root), output_errors(date_dir):
        date_dir.mkdir(exist_ok=True)
        _remove_partials(date_dir)  # what a killed run left: nobody else writes here while we hold the lock
        kept, todo = _plan(date_dir, config, overwrite)
        if kept:
            progress.log(f"keeping {len(kept)} drives already written with this configuration in {date_dir}")
        calib = write_calibration(date_dir)
        workers = min(workers or usable_cpus(), max(len(todo), 1))
        job = partial(_write_drive, date_dir, calib, config)
        try:
            written = run_jobs(job, todo, workers, progress, Jobs(lambda number: date_dir / drive_name(number)))
        except BaseException:  # the workers have stopped; a drive is redone whole, so a partial one only takes space
            _remove_partials(date_dir)
            raise
    drives = sorted(kept + written, key=lambda d: d.name)
    return SynthSummary(out_root, drives, workers)


def _remove_partials(date_dir: Path) -> None:
    """Hidden partial drives and files (``.<name>.partial``, ``.<name>.<pid>.partial``) of interrupted runs."""
    for leftover in date_dir.glob(".*.partial"):
        if leftover.is_dir() and not leftover.is_symlink():
            shutil.rmtree(leftover)
        else:
            leftover.unlink()


def _plan(date_dir: Path, config: SynthConfig, overwrite: bool) -> tuple[list[DriveSummary], list[int]]:
    """The drives to keep as they are and the numbers of those to write; any other drive in the way is refused."""
    kept, todo = [], []
    for number in config.drive_numbers():
        folder = date_dir / drive_name(number)
        if overwrite or not folder.exists():
            todo.append(number)
            continue
        truth = _read_truth(folder)
        why = (
            _made_otherwise(truth, config) if truth else "was not made by bevmod synth (no readable ground_truth.json)"
        )
        if truth is None or why is not None:
            raise InputError(
                f"drive folder already exists and {why}",
                folder,
                hint="write into another folder, or pass --overwrite to replace it",
            )
        counts = Counter(o["class"] for o in truth["objects"])
        moving = sum(any(o["moving"]) for o in truth["objects"])
        summary = DriveSummary(folder.name, folder, truth["frames"], dict(sorted(counts.items())), moving, 0.0)
        kept.append(dataclasses.replace(summary, kept=True))
    return kept, todo


def _read_truth(folder: Path) -> dict[str, Any] | None:
    try:
        truth = json.loads((folder / GROUND_TRUTH).read_text())
    except (OSError, ValueError):
        return None
    return truth if isinstance(truth, dict) and truth.get("format") == GROUND_TRUTH_FORMAT else None


def _made_otherwise(truth: dict[str, Any], config: SynthConfig) -> str | None:
    """How the run that wrote a drive differs from ``config`` and this installation, in words; None if it does not."""
    # A key a drive's record lacks was added since: the drive was made as its default makes them.
    old, new = {**SynthConfig().to_dict(), **truth.get("config", {})}, config.to_dict()
    changes = [f"{key} {old.get(key)} -> {new[key]}" for key in new if old.get(key) != new[key]]
    if changes:
        return "was made with another configuration (" + ", ".join(changes) + ")"
    old_versions, new_versions = truth.get("provenance", {}).get("versions", {}), versions()
    changes = [
        f"{name} {old_versions.get(name)} -> {new_versions.get(name)}"
        for name in SHAPING_VERSIONS
        if old_versions.get(name) != new_versions.get(name)
    ]
    return "was made by other versions (" + ", ".join(changes) + ")" if changes else None


def _write_drive(
    date_dir: Path, calib: Calibration, config: SynthConfig, number: int, progress: Progress
) -> DriveSummary:
    started = time.perf_counter()
    name = drive_name(number)
    final, tmp = date_dir / name, date_dir / f".{name}.partial"
    with output_errors(final):
        if tmp.exists():
            shutil.rmtree(tmp)
        scene = build_scene(config.seed, number, config.frames)
        T_velo_maps = T_velo_map(scene, calib.T_velo_imu)
        progress.start(name, name, scene.num_frames)
        vis = _write_frames(tmp, scene, calib, T_velo_maps, config, number, progress.advance)
        noise_rng = np.random.default_rng(np.random.SeedSequence([config.seed, number, 2]))
        annotations = annotate(scene, T_velo_maps, vis, config.annotation_noise, noise_rng)
        write_tracklets(tmp / "tracklet_labels.xml", annotations)
        _write_oxts(tmp / "oxts", scene, np.random.default_rng(np.random.SeedSequence([config.seed, number, 1])))
        _write_timestamps(tmp, scene, config)
        truth = ground_truth(scene, annotations, config, name)
        (tmp / GROUND_TRUTH).write_text(json.dumps(truth, indent=1) + "\n")
        if final.exists():  # --overwrite: a kill between these two lines leaves the partial, which a rerun redoes
            shutil.rmtree(final)
        tmp.rename(final)
    counts = Counter(a.object_type for a in annotations)
    moving = sum(any(o["moving"]) for o in truth["objects"])
    return DriveSummary(
        name, final, scene.num_frames, dict(sorted(counts.items())), moving, time.perf_counter() - started
    )


def _write_frames(
    folder: Path,
    scene: DriveScene,
    calib: Calibration,
    T_velo_maps: np.ndarray,
    config: SynthConfig,
    number: int,
    advance: Callable[[str], None],
) -> Visibility:
    """Render, scan and write every frame; return what camera 2 saw of each agent."""
    subfolders = ["image_02/data", "oxts/data"]
    if config.write_velodyne:
        subfolders.append("velodyne_points/data")
    if config.write_flow:
        subfolders.append("flow")
    for sub in subfolders:
        (folder / sub).mkdir(parents=True)
    camera = Camera(calib.P_cam2(config.image_size), config.image_size)
    rays = Rays.of(camera)
    T_imu_cam = invert(calib.T_cam2_imu)
    velodyne = Velodyne(invert(calib.T_velo_imu), fov_deg=config.velodyne_fov)
    vis = Visibility.empty(len(scene.tracks), scene.num_frames)
    previous = None
    for f in range(scene.num_frames):
        prims = scene.prims_at(f)
        T_map_cam = scene.T_map_imu[f] @ T_imu_cam
        shot = render(camera, T_map_cam, prims, scene.ground, scene.lighting, scene.texture_seed, rays)
        _write_png(folder / "image_02" / "data" / f"{f:010d}.png", sensor_noise(shot.rgb, (config.seed, number, f)))
        vis.record(f, scene, camera, invert(T_map_cam), T_velo_maps[f], shot)
        if config.write_velodyne:
            scan = velodyne.scan(scene.T_map_imu[f], prims, scene.ground, scene.texture_seed, (config.seed, number, f))
            # Through a file object: ndarray.tofile reports a full disk as a short write without errno.
            (folder / "velodyne_points" / "data" / f"{f:010d}.bin").write_bytes(scan.tobytes())
        if config.write_flow and previous is not None:
            flow, valid = flow_ground_truth(camera, scene, f, previous, shot, T_imu_cam, rays)
            write_flo(folder / "flow" / f"{f:010d}.flo", flow)
            write_valid(folder / "flow" / f"{f:010d}_valid.png", valid)
        previous = shot
        advance(drive_name(number))
    return vis


def _write_timestamps(folder: Path, scene: DriveScene, config: SynthConfig) -> None:
    """Every sensor of a frame shares its time; the Velodyne's sweep spans ±50 ms around it."""
    lines = [format_timestamp_ns(ns) + "\n" for ns in scene.timestamps_ns]
    (folder / "image_02" / "timestamps.txt").write_text("".join(lines))
    (folder / "oxts" / "timestamps.txt").write_text("".join(lines))
    if config.write_velodyne:
        half_sweep = 50_000_000
        for suffix, shift in (("", 0), ("_start", -half_sweep), ("_end", half_sweep)):
            text = "".join(format_timestamp_ns(ns + shift) + "\n" for ns in scene.timestamps_ns)
            (folder / "velodyne_points" / f"timestamps{suffix}.txt").write_text(text)


def _write_png(path: Path, rgb: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    path.write_bytes(data.tobytes())


def _write_oxts(folder: Path, scene: DriveScene, rng: np.random.Generator) -> None:
    packets = scene.ego.oxts_packets(scene.times, scene.geo, rng)
    for f, packet in enumerate(packets):
        (folder / "data" / f"{f:010d}.txt").write_text(format_packet(packet))
    (folder / "dataformat.txt").write_text(OXTS_DATAFORMAT)


def ground_truth(scene: DriveScene, annotations: list[Annotation], config: SynthConfig, name: str) -> dict[str, Any]:
    """The sidecar: ego poses, and per tracklet the truth before noise (world = IMU at frame 0)."""
    T_world_map = invert(scene.T_map_imu[0])
    objects = []
    for track_id, a in enumerate(annotations):
        agent = scene.traffic.agents[a.agent]
        track = scene.tracks[a.agent]
        frames = a.frames
        poses = [T_world_map @ scene.T_map_object(a.agent, f) for f in frames]
        speed = track.speed[frames]
        objects.append(
            {
                "track_id": track_id,
                "class": a.object_type,
                "first_frame": a.first_frame,
                "num_frames": len(frames),
                "behaviour": agent.behaviour,
                "size_lwh": list(agent.model.size_lwh),
                "moving": [bool(v > 0.0) for v in speed],
                "speed_mps": [float(v) for v in speed],
                "center_world": [[float(v) for v in T[:3, 3]] for T in poses],
                "yaw_world": [float(np.arctan2(T[1, 0], T[0, 0])) for T in poses],
            }
        )
    provenance = make_provenance("synth", config.to_dict(), {"drive": name})
    for varying in ("created_utc", "command", "host"):  # the sidecar is the same bytes for the same seed
        provenance.pop(varying)
    return {
        "format": GROUND_TRUTH_FORMAT,
        "drive": name,
        "frames": scene.num_frames,
        "image_size": list(config.image_size),
        "timestamps_ns": [int(v) for v in scene.timestamps_ns],
        "ego_poses": [[float(v) for v in T.reshape(-1)] for T in T_world_imu(scene.T_map_imu)],
        "ego_speed_mps": [float(v) for v in scene.traffic.ego.speed(scene.times)],
        "objects": objects,
        "seed": config.seed,
        "config": config.to_dict(),
        "provenance": provenance,
    }
