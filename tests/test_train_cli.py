"""`bevmod train` through the command on the real KITTI sample (as two drives): a run, its resume, and refusals."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from bevmod_cli.testing import bevmod, bevmod_ok

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def inputs(kitti_sample, tmp_path_factory):
    """Labels and flow of the real drive copied as drives 0001 and 0002."""
    folder = tmp_path_factory.mktemp("train_cli")
    date = folder / "kitti" / "2011_09_26"
    date.mkdir(parents=True)
    for calib in (kitti_sample / "2011_09_26").glob("calib_*.txt"):
        shutil.copy(calib, date / calib.name)
    for number in ("0001", "0002"):
        shutil.copytree(kitti_sample / "2011_09_26" / DRIVE, date / f"2011_09_26_drive_{number}_sync")
    labels, flow = folder / "labels.mcap", folder / "flow.h5"
    for args in (
        ("label", str(folder / "kitti"), "--out", str(labels), "--workers", "1"),
        ("flow", str(labels), "--out", str(flow), "--workers", "1", "--scale", "0.5"),
    ):
        bevmod_ok(*args)
    return labels, flow


def test_train_tiny_then_resume_the_finished_run(inputs, tmp_path):
    labels, flow = map(str, inputs)
    run = tmp_path / "run"
    # The KITTI sample has no Velodyne scans, so the LiDAR-supervised default ('depth') is refused (tested below);
    # 'lift' is the same network without the depth loss.
    options = (
        "--preset",
        "tiny",
        "--variant",
        "lift",
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--val-drives",
        "*_0002_sync",
    )
    result = bevmod_ok("train", labels, flow, "--out", str(run), *options, "--workers", "0", "--classes", "all")
    assert result.stdout.startswith(f"completed: {run} after 1/1 epochs; validation moving IoU")
    assert "initialised from scratch" in result.stdout
    assert "epoch 1/1" in result.stderr and "samples/s" in result.stderr  # the bar and the log
    for name in ("run.json", "log.txt", "best.pt", "last.pt", "state.pt", "metrics.jsonl", "metrics.csv", "curves.png"):
        assert (run / name).is_file(), name
    bevmod_ok("info", str(run / "best.pt"))

    again = bevmod("train", labels, flow, "--resume", str(run), "--workers", "0")
    assert again.returncode == 0 and again.stdout.startswith(f"completed: {run} after 1/1 epochs"), again.stderr


def _error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_refusals_are_one_line(inputs, tmp_path):
    labels, flow = map(str, inputs)
    assert "--resume continues the run's own configuration; drop --epochs" in _error_line(
        bevmod("train", labels, flow, "--resume", str(tmp_path), "--epochs", "3")
    )
    assert "give the run folder with --out" in _error_line(bevmod("train", labels, flow))
    assert "training split is empty" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "r"), "--preset", "tiny", "--val-drives", "*")
    )
    assert "flip_average 'always' is not one of auto, off" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "r"), "--preset", "tiny", "--flip-average", "always")
    )
    assert "preset 'huge' is not one of paper, tiny" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "r"), "--preset", "huge")
    )
    assert "no training frame has a depth map (no Velodyne scans)" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "d"), "--preset", "tiny", "--val-drives", "*_0002_sync")
    )
    assert "flow cache does not exist" in _error_line(bevmod("train", labels, str(tmp_path / "no.h5"), "--out", "r"))
