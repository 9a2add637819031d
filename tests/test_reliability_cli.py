"""`bevmod train`, `eval` and `predict` through the command, as an unlucky operator meets them.

A second run on the same output while the first runs (two real processes,
the first held by SIGSTOP once it holds its lock), kill -9 and the rerun, a
full disk (a small tmpfs made by the test), an output that is a file or on a
read-only file system: each user error is one line and exit 1, and nothing
half-written is left where a later stage would take it as complete.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from bevmod_cli.testing import bevmod, bevmod_ok, command, environment
from bevmod_core.testing import small_filesystem

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

TRAIN_OPTIONS = ("--preset", "tiny", "--batch-size", "2", "--val-drives", "*_0002_sync", "--workers", "0")


def error_line(result: subprocess.CompletedProcess[str]) -> str:
    """The one error line of a user error: exit 1, no traceback, nothing after it."""
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and result.stderr.strip().endswith(lines[0]), result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """Two synthetic drives of 8 frames, labelled, with flow, and a finished one-epoch `tiny` run."""
    folder = tmp_path_factory.mktemp("reliability_cli")
    kitti, labels, flow, run = folder / "kitti", folder / "labels.mcap", folder / "flow.h5", folder / "run"
    bevmod_ok("synth", str(kitti), "--drives", "2", "--frames", "8", "--size", "248x75")
    bevmod_ok("label", str(kitti), "--out", str(labels), "--workers", "1")
    bevmod_ok("flow", str(labels), "--out", str(flow), "--workers", "1")
    bevmod_ok("train", str(labels), str(flow), "--out", str(run), *TRAIN_OPTIONS, "--epochs", "1")
    return {"labels": labels, "flow": flow, "checkpoint": run / "best.pt", "folder": folder}


def stage_args(stage: str, inputs: dict[str, Path], out: Path, epochs: int = 1) -> list[str]:
    labels, flow = str(inputs["labels"]), str(inputs["flow"])
    if stage == "train":
        return ["train", labels, flow, "--out", str(out), *TRAIN_OPTIONS, "--epochs", str(epochs)]
    if stage == "eval":
        return ["eval", str(inputs["checkpoint"]), "--labels", labels, "--flow", flow, "--out", str(out)]
    return ["predict", str(inputs["checkpoint"]), labels, "--out", str(out)]


def lock_held(lock: Path) -> bool:
    """Whether some process holds a flock on ``lock`` (/proc/locks lists them by device:inode)."""
    if not lock.exists():
        return False
    inode = f":{lock.stat().st_ino} "
    return any(inode in line for line in Path("/proc/locks").read_text().splitlines())


def wait_for(condition, process: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + 300
    while not condition():
        assert process.poll() is None and time.monotonic() < deadline, f"the first run ended before {what}"
        time.sleep(0.001)


@pytest.mark.skipif(not Path("/proc/locks").exists(), reason="needs /proc/locks to see the first run's lock")
@pytest.mark.parametrize("stage", ["train", "eval", "predict"])
def test_a_second_run_on_the_same_output_is_refused_while_the_first_runs(inputs, tmp_path, stage):
    out = tmp_path / "out"
    args = stage_args(stage, inputs, out)
    first = subprocess.Popen(
        command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment()
    )
    try:
        wait_for(lambda: lock_held(out / ".lock"), first, "it held its lock")
        os.kill(first.pid, signal.SIGSTOP)  # it holds the output: keep it there while the second one tries
        second = bevmod(*args)
        assert error_line(second) == (
            f"error: {out}: another `bevmod {stage}` is writing this output (wait for it, or choose another output)"
        )
    finally:
        os.kill(first.pid, signal.SIGCONT)
    _, stderr = first.communicate(timeout=600)
    assert first.returncode == 0, stderr  # the first one finished its work, untouched by the second


def test_a_killed_train_is_finished_by_the_same_command_or_resumed(inputs, tmp_path):
    out = tmp_path / "run"
    args = stage_args("train", inputs, out, epochs=2)
    first = subprocess.Popen(command(*args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=environment())
    wait_for(lambda: (out / "run.json").exists(), first, "run.json was written")
    os.kill(first.pid, signal.SIGKILL)  # before its first epoch ends
    first.wait()
    assert not (out / "state.pt").exists()
    assert (
        "status: stopped before its first epoch was saved: the same command, or --resume"
        in bevmod_ok("info", str(out)).stdout
    )

    second = subprocess.Popen(command(*args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=environment())
    wait_for(lambda: (out / "state.pt").exists(), second, "epoch 1 was saved")  # restarted in place, then
    os.kill(second.pid, signal.SIGKILL)  # killed in epoch 2
    second.wait()
    assert "restarted" in (out / "log.txt").read_text()
    assert "status: stopped after epoch 1 of 2: --resume continues it" in bevmod_ok("info", str(out)).stdout
    assert error_line(bevmod(*args)).startswith(f"error: {out}: the output folder already holds a run (continue")

    resumed = bevmod("train", str(inputs["labels"]), str(inputs["flow"]), "--resume", str(out), "--workers", "0")
    assert resumed.returncode == 0 and resumed.stdout.startswith(f"completed: {out} after 2/2 epochs"), resumed.stderr
    assert not list(out.glob(".*.partial"))


def test_a_killed_eval_leaves_no_report_and_the_rerun_writes_it(inputs, tmp_path):
    out = tmp_path / "report"
    args = stage_args("eval", inputs, out)
    first = subprocess.Popen(command(*args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=environment())
    wait_for(lambda: lock_held(out / ".lock"), first, "it held its lock")
    os.kill(first.pid, signal.SIGKILL)
    first.wait()
    assert not (out / "report.json").exists() and not (out / "predictions.mcap").exists()
    bevmod_ok(*args)
    assert (out / "report.json").is_file() and (out / "predictions.mcap").is_file()


@pytest.mark.parametrize("stage", ["train", "eval", "predict"])
def test_an_output_that_is_a_file_is_one_line(inputs, tmp_path, stage):
    out = tmp_path / "taken"
    out.write_text("someone's file")
    line = error_line(bevmod(*stage_args(stage, inputs, out)))
    assert line.startswith(f"error: {out}: the ") and "is an existing file, not a folder (choose a folder)" in line
    assert out.read_text() == "someone's file"


@pytest.mark.parametrize("stage", ["train", "eval", "predict"])
def test_an_output_on_a_read_only_file_system_is_one_line(inputs, stage):
    with small_filesystem(1 << 20) as fs:
        remount = subprocess.run(["mount", "-o", "remount,ro", str(fs)], capture_output=True, text=True)
        if remount.returncode:
            pytest.skip(f"cannot remount the test file system read-only: {remount.stderr.strip()[:100]}")
        assert error_line(bevmod(*stage_args(stage, inputs, fs / "out"))) == (
            f"error: {fs / 'out'}: cannot write the output: the file system is read-only (choose a writable output)"
        )
        assert "is not writable (choose a writable output)" in error_line(bevmod(*stage_args(stage, inputs, fs)))


# What each stage may leave on a full disk: never the files a later stage or a user takes as its complete result.
COMPLETE = {
    "train": ("state.pt", "last.pt", "best.pt"),
    "eval": ("report.json",),
    "predict": ("predictions.mcap", "objects.jsonl"),
}


@pytest.mark.parametrize(("stage", "size"), [("train", 1 << 20), ("eval", 64 << 10), ("predict", 64 << 10)])
def test_a_full_disk_is_one_line_naming_the_output_and_leaves_nothing_half_written(inputs, stage, size):
    with small_filesystem(size) as fs:
        out = fs / "out"
        line = error_line(bevmod(*stage_args(stage, inputs, out)))
        found = re.match(rf"error: {re.escape(str(out))}/([\w.]+): cannot write the output: no space left", line)
        assert found, line
        if stage != "eval":  # eval's predictions.mcap is written without an estimate of its size
            assert re.search(r"\(it needs about [0-9.]+ MB; [0-9.]+ MB free; free space or choose", line), line
        assert not [name for name in COMPLETE[stage] if (out / name).exists()]
        assert not list(out.rglob(".*.partial"))
