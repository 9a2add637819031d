"""`bevmod flow` on the labels of synthetic drives: the cache, a kill -9 and its resume, the rerun, one-line errors.

The command runs in this process (through `bevmod_cli.main.main`, which maps
user errors to one line and exit 1) except where it must be killed: each
`bevmod` process pays the import of every stage.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from bevmod_cli.testing import bevmod, command
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.testing import small_filesystem
from bevmod_flow import flow_cache
from bevmod_label import label_kitti
from bevmod_synth import SynthConfig, generate


@pytest.fixture(scope="module")
def labels(tmp_path_factory):
    """The labels MCAP of one synthetic drive of 24 frames at 310x94."""
    folder = tmp_path_factory.mktemp("synthetic")
    generate(folder / "kitti", SynthConfig(drives=1, frames=24, image_size=(310, 94), write_velodyne=False))
    label_kitti(folder / "kitti", folder / "labels.mcap")
    return folder / "labels.mcap"


def test_a_killed_flow_resumes_to_the_uninterrupted_result_and_a_rerun_does_nothing(labels, tmp_path, bevmod_here):
    out = tmp_path / "flow.h5"
    argv = command("flow", str(labels), "--out", str(out), "--workers", "2")
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not (tmp_path / "flow.h5.parts").exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    os.kill(process.pid, signal.SIGKILL)  # while its workers start or compute
    process.wait()
    assert not out.exists()

    code, stdout, _ = bevmod_here("flow", str(labels), "--out", str(out), "--workers", "2")
    assert code == 0 and stdout.startswith(f"wrote {out}: 23 frames of 1 drive") and "frames/s" in stdout
    flow_cache(labels, tmp_path / "reference.h5", workers=1)
    with FlowCacheReader(out) as a, FlowCacheReader(tmp_path / "reference.h5") as b:
        assert a.frames() == b.frames() and a.artifact_id == b.artifact_id
        for key in a.frames():
            np.testing.assert_array_equal(a.flow(*key), b.flow(*key))
    before = out.stat().st_mtime_ns
    code, stdout, _ = bevmod_here("flow", str(labels), "--out", str(out))
    assert code == 0 and "is up to date" in stdout and out.stat().st_mtime_ns == before


def test_user_errors_are_one_line_and_exit_1(labels, tmp_path, bevmod_here):
    out = tmp_path / "flow.h5"
    assert bevmod_here("flow", str(labels), "--out", str(out), "--scale", "0.25")[0] == 0
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not an mcap")
    blocker = tmp_path / "file"
    blocker.write_text("")
    cases = [
        (
            ["flow", str(labels), "--out", str(out), "--scale", "0.25", "--preset", "fast"],
            "computed with other settings",
        ),
        (["flow", str(labels), "--out", str(out), "--scale", "0"], "flow scale must be in (0, 1]"),
        (["flow", str(labels), "--out", str(out), "--backend", "pwc"], "unknown flow backend 'pwc'"),
        (["flow", str(labels), "--out", str(out), "--backend", "raft"], "the raft backend needs its weights file"),
        (["flow", str(labels), "--out", str(out), "--weights", str(labels)], "flow backend 'dis' takes no weights"),
        (["flow", str(not_mcap), "--out", str(out)], "not a readable MCAP file"),
        (["flow", str(labels), "--out", str(blocker / "flow.h5")], "is an existing file, not a folder"),
        (["flow", str(labels), "--out", str(tmp_path)], "output path is a folder"),
        (["flow", str(labels), "--out", str(out), "--workers", "-2"], "workers must be a whole number >= 1, got -2"),
        (["flow", str(labels), "--out", str(out), "--shard", "3/2"], "shard 3/2: need 1 <= K <= N"),
        (["flow", str(labels), "--out", str(out), "--shard", "half"], "--shard 'half' is not K/N"),
        (["flow", str(labels), "--out", str(out), "--shard", "1/2", "--merge"], "not both"),
    ]
    for args, message in cases:
        code, _, stderr = bevmod_here(*args)
        lines = stderr.strip().splitlines()
        assert code == 1 and len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], stderr
    code, stdout, _ = bevmod_here(
        "flow", str(labels), "--out", str(out), "--scale", "0.25", "--preset", "fast", "--force"
    )
    assert code == 0 and stdout.startswith(f"wrote {out}")


@pytest.fixture(scope="module")
def two_drives(tmp_path_factory):
    """The labels MCAP of two synthetic drives of 12 frames at 310x94."""
    folder = tmp_path_factory.mktemp("two_drives")
    generate(folder / "kitti", SynthConfig(drives=2, frames=12, image_size=(310, 94), write_velodyne=False))
    label_kitti(folder / "kitti", folder / "labels.mcap")
    return folder / "labels.mcap"


def test_shards_then_a_merge_make_the_cache_of_one_run(two_drives, tmp_path, bevmod_here):
    out = tmp_path / "flow.h5"
    flow = ["flow", str(two_drives), "--out", str(out), "--scale", "0.5"]
    code, stdout, _ = bevmod_here(*flow, "--shard", "1/2")
    assert code == 0 and stdout.startswith("shard 1/2: 11 frames of 1 drive in ") and "--merge" in stdout
    assert not out.exists()
    code, _, stderr = bevmod_here(*flow, "--merge")
    assert code == 1 and "cannot merge: 11 frames of 1 drive have no part yet" in stderr
    assert bevmod_here(*flow, "--shard", "2/2", "--workers", "2")[0] == 0
    code, stdout, _ = bevmod_here(*flow, "--merge")
    assert code == 0 and stdout.startswith(f"wrote {out}: 22 frames of 2 drives (0 computed, 22 from earlier")
    assert bevmod_here("flow", str(two_drives), "--out", str(tmp_path / "one.h5"), "--scale", "0.5")[0] == 0
    with FlowCacheReader(out) as a, FlowCacheReader(tmp_path / "one.h5") as b:
        assert a.artifact_id == b.artifact_id and a.frames() == b.frames()
        for key in a.frames():
            np.testing.assert_array_equal(a.flow(*key), b.flow(*key))
    code, stdout, _ = bevmod_here(*flow, "--shard", "1/2")
    assert code == 0 and "is up to date" in stdout


def _lock_held(lock: Path) -> bool:
    """Whether some process holds a flock on ``lock`` (read from /proc/locks, without taking it)."""
    if not lock.exists():
        return False
    inode = f":{lock.stat().st_ino} "
    return any(inode in line for line in Path("/proc/locks").read_text().splitlines())


@pytest.mark.skipif(not Path("/proc/locks").exists(), reason="needs /proc/locks to see the first run's lock")
def test_a_second_concurrent_writer_is_refused(labels, tmp_path, bevmod_here):
    out = tmp_path / "flow.h5"
    argv = command("flow", str(labels), "--out", str(out), "--workers", "1")
    first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        deadline = time.monotonic() + 120
        while not _lock_held(tmp_path / "flow.h5.parts" / "lock"):
            assert first.poll() is None and time.monotonic() < deadline, "the first run never held its lock"
            time.sleep(0.001)
        os.kill(first.pid, signal.SIGSTOP)  # it holds the output: keep it there while the second one tries
        code, _, stderr = bevmod_here("flow", str(labels), "--out", str(out))
        assert code == 1 and "another `bevmod flow` is writing this output" in stderr
        assert len(stderr.strip().splitlines()) == 1
    finally:
        os.kill(first.pid, signal.SIGCONT)
    stdout, _ = first.communicate(timeout=300)
    assert first.returncode == 0 and stdout.startswith(f"wrote {out}")


def test_a_full_disk_is_one_line_and_exit_1_not_a_crash(labels):
    with small_filesystem(1_000_000) as root:
        out = root / "flow.h5"
        result = bevmod("flow", str(labels), "--out", str(out), "--workers", "2")
        errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
        assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
        assert len(errors) == 1 and result.stderr.strip().endswith(errors[0])  # progress lines above it, no more
        assert errors[0].startswith(f"error: {out}: cannot write the output: no space left on the device")
        assert "it needs about" in errors[0] and not out.exists()


def test_an_output_on_a_read_only_file_system_is_one_line(labels, bevmod_here):
    with small_filesystem(1_000_000) as root:
        remount = subprocess.run(["mount", "-o", "remount,ro", str(root)], capture_output=True, text=True)
        if remount.returncode != 0:
            pytest.skip(f"cannot remount read-only: {remount.stderr.strip()[:120]}")
        code, _, stderr = bevmod_here("flow", str(labels), "--out", str(root / "flow.h5"))
        lines = stderr.strip().splitlines()
        assert (
            code == 1
            and len(lines) == 1
            and lines[0] == f"error: {root}: the output folder is not writable (choose a writable output)"
        )
