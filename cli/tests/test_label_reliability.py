"""`bevmod label` as an unlucky operator meets it: impossible OXTS and calibration values, bad frames, bad options,
a full disk, a second writer, a killed worker, shards. Each user error is one line on stderr and exit 1."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from bevmod_cli.testing import bevmod, bevmod_ok, command
from bevmod_core.parts import PartsFolder
from bevmod_core.testing import small_filesystem

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

DATE = "2011_09_26"
DRIVE = f"{DATE}_drive_0001_sync"
OTHER = f"{DATE}_drive_0002_sync"


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    """A user error found before any work: stderr is that one line."""
    assert result.returncode == 1, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def the_error_line(stderr: str) -> str:
    """A user error met while working: the progress bars' last state, then the one error line, no traceback."""
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr and lines[-1].startswith("error: "), stderr
    assert sum(line.startswith("error: ") for line in lines) == 1, stderr
    return lines[-1]


@pytest.fixture
def root(kitti_sample: Path, tmp_path: Path) -> Path:
    """The real drive twice (0001 and 0002), without the cameras bevmod does not read."""
    root = tmp_path / "kitti"
    (root / DATE).mkdir(parents=True)
    for calib in (kitti_sample / DATE).glob("calib_*.txt"):
        shutil.copy(calib, root / DATE / calib.name)
    for name in (DRIVE, OTHER):
        shutil.copytree(kitti_sample / DATE / DRIVE, root / DATE / name, ignore=shutil.ignore_patterns("image_0[013]"))
    return root


def set_oxts(root: Path, frame: int, column: int, value: str) -> Path:
    path = root / DATE / DRIVE / "oxts" / "data" / f"{frame:010d}.txt"
    values = path.read_text().split()
    values[column] = value
    path.write_text(" ".join(values))
    return path


@pytest.mark.parametrize(
    ("frame", "column", "value", "message"),
    [
        (37, 5, "nan", "OXTS field 'yaw' is nan"),
        (37, 5, "inf", "OXTS field 'yaw' is inf"),
        (0, 0, "nan", "'lat' is nan"),
    ],
)
def test_a_non_finite_oxts_value_is_one_line_naming_the_packet(root, tmp_path, frame, column, value, message):
    packet = set_oxts(root, frame, column, value)
    line = one_error_line(bevmod("label", str(root), "--out", str(tmp_path / "x.mcap"), "--workers", "1"))
    assert message in line and str(packet) in line and "--skip-invalid" in line
    assert not (tmp_path / "x.mcap").exists()


def test_a_calibration_nan_is_one_line_naming_the_file(root, tmp_path):
    path = root / DATE / "calib_cam_to_cam.txt"
    path.write_text(path.read_text().replace("P_rect_02: 7.215377e+02", "P_rect_02: nan"))
    line = one_error_line(bevmod("label", str(root), "--out", str(tmp_path / "x.mcap")))
    assert f"{path}: line" in line and "(P_rect_02) holds a non-finite value" in line


def test_a_zero_byte_frame_is_one_line_and_skip_invalid_skips_its_drive(root, tmp_path):
    png = root / DATE / OTHER / "image_02" / "data" / "0000000003.png"
    png.write_bytes(b"")
    out = tmp_path / "x.mcap"
    line = one_error_line(bevmod("label", str(root), "--out", str(out)))
    assert f"{png}: frame is an empty file (0 bytes), not a PNG" in line
    result = bevmod_ok("label", str(root), "--out", str(out), "--skip-invalid")
    assert f"wrote {out}: 1 drives" in result.stdout
    assert f"skipped {OTHER}: {png}: frame is an empty file" in result.stdout
    assert f"no Velodyne scans, labelled without depth: {DRIVE}" in result.stdout


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--workers", "-2", "workers must be a whole number >= 1, got -2"),
        ("--shard", "3", "--shard '3' is not K/N"),
        ("--shard", "3/2", "shard 3/2: need 1 <= K <= N"),
    ],
)
def test_bad_options_are_one_line(root, tmp_path, option, value, message):
    line = one_error_line(bevmod("label", str(root), "--out", str(tmp_path / "x.mcap"), option, value))
    assert message in line
    assert list(tmp_path.glob("x.mcap*")) == []


def test_an_output_under_a_file_is_one_line(root, tmp_path):
    (tmp_path / "file").write_text("x")
    line = one_error_line(bevmod("label", str(root), "--out", str(tmp_path / "file" / "x.mcap")))
    assert f"{tmp_path / 'file'}: the output folder is an existing file, not a folder" in line


def test_a_full_disk_is_one_line_naming_the_output_and_the_space(root):
    with small_filesystem(512 << 10) as fs:
        out = fs / "labels.mcap"
        result = bevmod("label", str(root), "--out", str(out), "--workers", "2")
        assert result.returncode == 1
        line = the_error_line(result.stderr)
        assert line.startswith(f"error: {out}: cannot write the output: no space left on the device")
        assert re.search(r"it needs about [\d.]+ MB; [\d.]+ MB free", line), line
        assert not out.exists() and not list(fs.rglob("*.partial"))


def test_a_second_writer_is_refused(root, tmp_path):
    out = tmp_path / "x.mcap"
    with PartsFolder(out, "label"):  # what a running `bevmod label --out x.mcap` holds
        line = one_error_line(bevmod("label", str(root), "--out", str(out)))
    assert (
        line == f"error: {out}: another `bevmod label` is writing this output (wait for it, or choose another output)"
    )


def test_shards_then_a_plain_run_print_the_artifact_of_one_run(root, tmp_path):
    whole = bevmod_ok("label", str(root), "--out", str(tmp_path / "whole.mcap"))
    out = tmp_path / "x.mcap"
    for k in (1, 2):
        shard = bevmod_ok("label", str(root), "--out", str(out), "--shard", f"{k}/2")
        assert f"shard {k}/2: 1 drives, 108 frames" in shard.stdout and not out.exists()
    merged = bevmod_ok("label", str(root), "--out", str(out), "--merge")
    artifact = re.search(r"artifact (\w+)", whole.stdout)[1]
    assert f"2 reused from earlier runs, artifact {artifact}" in merged.stdout


@pytest.fixture(scope="module")
def long_drives(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three copies of a synthetic drive of 40 frames with Velodyne scans (about a second each to label)."""
    from bevmod_synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("long") / "kitti"
    generate(root, SynthConfig(drives=1, frames=40, seed=9, image_size=(310, 94)))
    for number in (2, 3):
        shutil.copytree(root / DATE / DRIVE, root / DATE / f"{DATE}_drive_{number:04d}_sync")
    return root


def partial_of_a_worker(out: Path, process: subprocess.Popen[str], finished: int) -> tuple[int, str]:
    """(pid, drive) of a worker of ``process`` writing its part, once ``finished`` parts are done."""
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        if parts.is_dir() and len(list(parts.glob("*.mcap"))) >= finished:
            for tmp in parts.glob(".*.partial"):
                drive, pid = tmp.name[1:].split(".")[0], int(tmp.name.split(".")[-2])
                stat = Path(f"/proc/{pid}/stat")
                if stat.exists() and int(stat.read_text().rsplit(")", 1)[1].split()[1]) == process.pid:
                    return pid, drive
        time.sleep(0.005)
    raise AssertionError("no worker was seen writing a part")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers through /proc")
def test_kill_9_of_a_worker_is_one_line_and_the_rerun_resumes(long_drives, tmp_path):
    out = tmp_path / "x.mcap"
    argv = command("label", str(long_drives), "--out", str(out), "--workers", "2")
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pid, drive = partial_of_a_worker(out, process, finished=1)
    os.kill(pid, signal.SIGKILL)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 1
    line = the_error_line(stderr)
    assert f"{drive}: a worker process died (killed by SIGKILL" in line and "while labelling this drive" in line
    rerun = bevmod_ok("label", str(long_drives), "--out", str(out), "--workers", "2")
    assert "reused from earlier runs" in rerun.stdout and not out.with_name("x.mcap.parts").exists()


def test_a_second_concurrent_run_is_refused(long_drives, tmp_path):
    out = tmp_path / "x.mcap"
    argv = command("label", str(long_drives), "--out", str(out), "--workers", "1")
    first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(out.with_name("x.mcap.parts").glob(".*.partial")) and time.monotonic() < deadline:
            assert first.poll() is None, first.communicate()
            time.sleep(0.01)
        # it holds the output: keep it there while the second one starts (its imports outlast the first's 3 drives)
        os.kill(first.pid, signal.SIGSTOP)
        line = one_error_line(bevmod("label", str(long_drives), "--out", str(out)))
        assert "another `bevmod label` is writing this output" in line
    finally:
        os.kill(first.pid, signal.SIGCONT)
        _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr  # the first run is not disturbed
