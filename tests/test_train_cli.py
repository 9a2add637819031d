"""`bevmod train` through the command on the real KITTI sample (as two drives): a run, its resume, and refusals."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from bevmod_cli.testing import bevmod, bevmod_ok
from bevmod_train import load_run_config

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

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


def test_a_run_repeats_from_its_config_file_and_set_reaches_every_field(inputs, tmp_path):
    labels, flow = map(str, inputs)
    first, second = tmp_path / "first", tmp_path / "second"
    sets = ("--set", "preset=tiny", "--set", "variant=lift", "--set", "epochs=1", "--set", "batch_size=2")
    sets += ("--set", "val_drives=['*_0002_sync']", "--set", "model.encoder_width=8", "--set", "model.grid.cell=1.0")
    bevmod_ok("train", labels, flow, "--out", str(first), *sets, "--set", "workers=0")
    resolved = load_run_config(first)
    assert (resolved.model.encoder_width, resolved.model.grid.cell, resolved.variant) == (8, 1.0, "lift")
    bevmod_ok("train", labels, flow, "--out", str(second), "--config", str(first / "config.toml"))
    assert load_run_config(second) == resolved
    assert [json.loads(line)["train_loss"] for line in (first / "metrics.jsonl").read_text().splitlines()] == [
        json.loads(line)["train_loss"] for line in (second / "metrics.jsonl").read_text().splitlines()
    ]
    # the command's own options win over --set, which wins over the file
    bevmod_ok("train", labels, flow, "--out", str(tmp_path / "third"), "--config", str(first / "config.toml"),
              "--set", "lr=0.002", "--lr", "0.003")  # fmt: skip
    assert load_run_config(tmp_path / "third").lr == 0.003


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
    assert "--set 'lr' is not FIELD=VALUE" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "r"), "--set", "lr")
    )
    assert "unknown training configuration keys ['learning_rate']" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "r"), "--set", "learning_rate=1")
    )
    (tmp_path / "bad.toml").write_text("lr = ")
    assert "not a TOML configuration file" in _error_line(
        bevmod("train", labels, flow, "--out", str(tmp_path / "r"), "--config", str(tmp_path / "bad.toml"))
    )
    assert "flow cache does not exist" in _error_line(bevmod("train", labels, str(tmp_path / "no.h5"), "--out", "r"))
