"""`bevmod label`: motion precision/recall on synthetic drives, labelling speed against kitti2mcap, reader speed.

    python -m benchmarks.bench_label                        # generates the synthetic drives (bevmod synth)
    python -m benchmarks.bench_label --eval-root R --speed-root S   # reuse drives written before

1. Precision and recall of "moving" per object-frame against `ground_truth.json`,
   on ``--eval-drives`` drives of ``--eval-frames`` frames with the default
   annotation noise (tiny images: the decision does not look at pixels).
2. Labelling frames per second on one 1242x375 drive, one process, and the peer
   figure: `kitti2mcap --no-lidar` (camera 2 as raw images, IMU, tf; no labels)
   on the same drive in the same run.
3. `LabelsReader` frames per second decoding image + BEV + front view at
   1242x375, in random (drive, frame) order.
"""

from __future__ import annotations

import argparse
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine
from bevmod_core.kitti import find_drives
from bevmod_core.labels import LabelsReader
from bevmod_label import label_kitti
from bevmod_label.evaluate import motion_agreement, read_ground_truth
from bevmod_synth import SynthConfig, generate


def precision_recall(root: Path, work: Path) -> None:
    out = work / "eval.mcap"
    label_kitti(root, out)
    truth = {d.name: read_ground_truth(d.path) for d in find_drives(root)}
    with LabelsReader(out) as labels:
        for labelled_only in (False, True):
            c = motion_agreement(labels, truth, labelled_only=labelled_only)
            what = "labelled objects (class, FOV, range)" if labelled_only else "all tracklets"
            print(
                f"  {what}: {c.object_frames} object-frames, tp {c.counts.tp} fp {c.counts.fp} fn {c.counts.fn} tn {c.counts.tn}: "
                f"precision {c.precision:.4f} recall {c.recall:.4f}"
            )


def labelling_speed(root: Path, work: Path) -> None:
    drive = find_drives(root)[0]
    started = time.perf_counter()
    label_kitti(root, work / "speed.mcap", pattern=drive.name, workers=1)
    ours = time.perf_counter() - started
    print(f"  bevmod label: {drive.num_frames / ours:.1f} frames/s ({ours:.2f} s, {drive.num_frames} frames)")
    peer = shutil.which("kitti2mcap")
    if peer is None:
        print("  kitti2mcap: not installed (pip install kitti2mcap)")
        return
    cmd = [peer, "--kitti-dir", str(root), "--date", drive.id.date, "--drive", drive.id.number]
    cmd += ["--output", str(work / "peer.mcap"), "--no-lidar"]
    started = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    theirs = time.perf_counter() - started
    print(f"  kitti2mcap --no-lidar: {drive.num_frames / theirs:.1f} frames/s ({theirs:.2f} s, same drive)")


def reader_speed(path: Path, repeats: int) -> None:
    with LabelsReader(path) as labels:
        keys = [k for k in labels.frames if k.has_image] * repeats
        random.Random(0).shuffle(keys)
        started = time.perf_counter()
        for k in keys:
            image = labels.image(k.drive, k.frame)
            labels.bev(k.drive, k.frame)
            labels.front_view(k.drive, k.frame)
        elapsed = time.perf_counter() - started
    h, w = image.shape[:2]
    print(f"  LabelsReader image+bev+front view at {w}x{h}: {len(keys) / elapsed:.1f} frames/s (random order)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eval-root", type=Path, help="KITTI root of synthetic drives with ground truth")
    parser.add_argument("--eval-drives", type=int, default=8)
    parser.add_argument("--eval-frames", type=int, default=300)
    parser.add_argument("--speed-root", type=Path, help="KITTI root of 1242x375 synthetic drives with Velodyne")
    parser.add_argument("--speed-frames", type=int, default=20)
    args = parser.parse_args()
    print(machine())
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        eval_root = args.eval_root
        if eval_root is None:
            eval_root = work / "eval"
            config = SynthConfig(
                args.eval_drives, args.eval_frames, seed=11, image_size=(124, 38), write_velodyne=False
            )
            generate(eval_root, config)
        print(f"moving per object-frame, synthetic drives under {eval_root} (default annotation noise):")
        precision_recall(eval_root, work)
        speed_root = args.speed_root
        if speed_root is None:
            speed_root = work / "speed"
            generate(speed_root, SynthConfig(1, args.speed_frames, seed=12, image_size=(1242, 375)))
        print("labelling speed, one process:")
        labelling_speed(speed_root, work)
        print("reading:")
        reader_speed(work / "speed.mcap", repeats=5)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
