"""`bevmod label` then `bevmod flow` on the real KITTI sample: the cache, the rerun, and one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest


def bevmod(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bevmod_cli", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def labels(kitti_sample, tmp_path_factory):
    path = tmp_path_factory.mktemp("labels") / "labels.mcap"
    result = bevmod("label", str(kitti_sample), "--out", str(path), "--workers", "1")
    assert result.returncode == 0, result.stderr
    return path


def test_flow_writes_the_cache_and_a_rerun_does_nothing(labels, tmp_path):
    out = tmp_path / "flow.h5"
    result = bevmod("flow", str(labels), "--out", str(out), "--workers", "2", "--scale", "0.5")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"wrote {out}: 5 frames of 1 drive") and "frames/s" in result.stdout
    rerun = bevmod("flow", str(labels), "--out", str(out), "--scale", "0.5")
    assert rerun.returncode == 0 and "is up to date" in rerun.stdout
    info = bevmod("info", str(out))
    assert info.returncode == 0 and "labels_artifact_id" in info.stdout


def _error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 1 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_changed_settings_are_refused_in_one_line_unless_forced(labels, tmp_path):
    out = tmp_path / "flow.h5"
    assert bevmod("flow", str(labels), "--out", str(out), "--scale", "0.5").returncode == 0
    line = _error_line(bevmod("flow", str(labels), "--out", str(out), "--scale", "0.5", "--preset", "fast"))
    assert "computed with other settings" in line and "--force" in line
    forced = bevmod("flow", str(labels), "--out", str(out), "--scale", "0.5", "--preset", "fast", "--force")
    assert forced.returncode == 0, forced.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--backend", "raft"], "unknown flow backend 'raft'"),
        (["--preset", "slowest"], "has no preset 'slowest'"),
        (["--scale", "0"], "flow scale must be in (0, 1]"),
    ],
)
def test_bad_options_are_one_line(labels, tmp_path, args, message):
    assert message in _error_line(bevmod("flow", str(labels), "--out", str(tmp_path / "flow.h5"), *args))


def test_bad_inputs_are_one_line(labels, tmp_path):
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not an mcap")
    assert "not a readable MCAP file" in _error_line(bevmod("flow", str(not_mcap), "--out", str(tmp_path / "f.h5")))
    blocker = tmp_path / "file"
    blocker.write_text("")
    line = _error_line(bevmod("flow", str(labels), "--out", str(blocker / "flow.h5")))
    assert "cannot write the output" in line
