"""`bevmod flow` on the labels of synthetic drives: the cache, a kill -9 and its resume, the rerun, one-line errors.

The command runs in this process (through `bevmod_cli.main.main`, which maps
user errors to one line and exit 1) except where it must be killed: each
`bevmod` process pays the import of every stage.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bevmod_cli.main import main
from bevmod_core.flowcache import FlowCacheReader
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


@pytest.fixture
def bevmod(monkeypatch, capsys):
    def run(*args: str) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["bevmod", *args])
        with pytest.raises(SystemExit) as exit_:
            main()
        captured = capsys.readouterr()
        return exit_.value.code or 0, captured.out, captured.err

    return run


def test_a_killed_flow_resumes_to_the_uninterrupted_result_and_a_rerun_does_nothing(labels, tmp_path, bevmod):
    out = tmp_path / "flow.h5"
    command = [sys.executable, "-m", "bevmod_cli", "flow", str(labels), "--out", str(out), "--workers", "2"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not (tmp_path / "flow.h5.parts").exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    os.kill(process.pid, signal.SIGKILL)  # while its workers start or compute
    process.wait()
    assert not out.exists()

    code, stdout, _ = bevmod("flow", str(labels), "--out", str(out), "--workers", "2")
    assert code == 0 and stdout.startswith(f"wrote {out}: 23 frames of 1 drive") and "frames/s" in stdout
    flow_cache(labels, tmp_path / "reference.h5", workers=1)
    with FlowCacheReader(out) as a, FlowCacheReader(tmp_path / "reference.h5") as b:
        assert a.frames() == b.frames() and a.artifact_id == b.artifact_id
        for key in a.frames():
            np.testing.assert_array_equal(a.flow(*key), b.flow(*key))
    before = out.stat().st_mtime_ns
    code, stdout, _ = bevmod("flow", str(labels), "--out", str(out))
    assert code == 0 and "is up to date" in stdout and out.stat().st_mtime_ns == before


def test_user_errors_are_one_line_and_exit_1(labels, tmp_path, bevmod):
    out = tmp_path / "flow.h5"
    assert bevmod("flow", str(labels), "--out", str(out), "--scale", "0.25")[0] == 0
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
        (["flow", str(labels), "--out", str(out), "--backend", "raft"], "unknown flow backend 'raft'"),
        (["flow", str(not_mcap), "--out", str(out)], "not a readable MCAP file"),
        (["flow", str(labels), "--out", str(blocker / "flow.h5")], "cannot write the output"),
    ]
    for args, message in cases:
        code, _, stderr = bevmod(*args)
        lines = stderr.strip().splitlines()
        assert code == 1 and len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], stderr
    code, stdout, _ = bevmod("flow", str(labels), "--out", str(out), "--scale", "0.25", "--preset", "fast", "--force")
    assert code == 0 and stdout.startswith(f"wrote {out}")
