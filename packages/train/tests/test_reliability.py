"""A training run stopped at any point is taken up in place: kill -9 at each phase, a full disk, then rerun or resume.

The killed runs are real processes (`CHILD` below) that SIGKILL themselves at
a chosen point: when a phase starts, or while a file is being saved (half of
its temporary file written, or all of it but not yet renamed). Each is then
finished by a rerun of the same command or by ``--resume``, and compared with
an uninterrupted run of the same configuration: the same weights, optimiser
state, schedule, random states, history, last.pt and best.pt, bit for bit
(CPU, one thread, a seed).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from train_inputs import small_config

from bevmod_core.errors import ConfigError, InputError
from bevmod_core.testing import small_filesystem
from bevmod_model import load_checkpoint
from bevmod_train.run import train
from bevmod_train.state import load_state

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

# Runs one training in a process of its own and SIGKILLs it at the point named by its last argument:
#   start:KEY      when the progress task KEY starts ("epoch 1": run.json written, no checkpoint yet)
#   advance:KEY    at the first step of task KEY ("prepare training": while the samples are prepared)
#   write:NAME:N   during the N-th save of NAME: half of its temporary file is written
#   rename:NAME:N  after the N-th save of NAME is written whole, before it is renamed into place
CHILD = r"""
import json, os, signal, sys
from pathlib import Path
import torch
from bevmod_train.config import TrainConfig
from bevmod_train.run import train

labels, flow, out, config_json, kill_at = sys.argv[1:]
config = TrainConfig.from_dict(json.loads(config_json))
what, _, target = kill_at.partition(":")
name, _, nth = target.partition(":")
saves = {"count": 0}

def die():
    os.kill(os.getpid(), signal.SIGKILL)

def our_save(path):
    if Path(path).name.startswith(f".{name}."):
        saves["count"] += 1
        return saves["count"] == int(nth)
    return False

class Progress:
    def start(self, key, description, total):
        if what == "start" and key == name:
            die()
    def advance(self, key, steps=1):
        if what == "advance" and key == name:
            die()
    def log(self, message):
        pass

if what == "write":
    save = torch.save
    def half_written_save(obj, f, *args, **kwargs):
        save(obj, f, *args, **kwargs)
        if our_save(f.name):
            f.flush()
            f.truncate(os.path.getsize(f.name) // 2)
            die()
    torch.save = half_written_save
elif what == "rename":
    replace = os.replace
    def unrenamed(src, dst):
        if our_save(src):
            die()
        replace(src, dst)
    os.replace = unrenamed
train(labels, flow, out, config, Progress())
"""

TIMING = ("seconds", "samples_per_s")


def killed_run(inputs, out: Path, config, kill_at: str) -> None:
    """Train ``config`` into ``out`` in another process, killed with SIGKILL at ``kill_at``."""
    command = [sys.executable, "-c", CHILD, str(inputs.labels), str(inputs.flow), str(out)]
    command += [json.dumps(config.to_dict()), kill_at]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert result.returncode == -signal.SIGKILL, result.stderr


def config_():
    return small_config(epochs=3)  # flips and jitter on: the augmentation replays too


def best_after(run: Path, epochs: int) -> int:
    """The epoch of best.pt after ``epochs`` epochs of ``run``: the first with the highest validation IoU."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()][:epochs]
    best_epoch, best = rows[0]["epoch"], rows[0]["val_moving_iou_at_threshold"]
    for row in rows[1:]:
        if (value := row["val_moving_iou_at_threshold"]) is not None and (best is None or value > best):
            best_epoch, best = row["epoch"], value
    return best_epoch


@pytest.fixture(scope="module")
def straight(three_drives, tmp_path_factory) -> Path:
    """The uninterrupted run every interrupted one must end as; its epoch 2 improves best.pt.

    Whether epoch 3 improves it too depends on the CPU's rounding (it did with AMX, not on an AVX2-only CPU), so
    the cases below expect best.pt where this run put it.
    """
    out = tmp_path_factory.mktemp("straight") / "run"
    summary = train(three_drives.labels, three_drives.flow, out, config_())
    assert summary.status == "completed" and summary.best.epoch == best_after(out, 3)
    assert best_after(out, 2) == 2  # so that a kill can leave best.pt ahead of the state (the cases below)
    return out


def same(a: Any, b: Any, where: str = "") -> None:
    """Equal, tensors bit for bit, through nested dicts and lists; the history's timings aside."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif isinstance(a, dict):
        keys = [k for k in a if k not in TIMING]
        assert keys == [k for k in b if k not in TIMING], where
        for key in keys:
            same(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def assert_same_run(folder: Path, straight: Path) -> None:
    same(load_state(straight / "state.pt"), load_state(folder / "state.pt"), "state.pt")
    for name in ("last.pt", "best.pt"):
        ours, theirs = load_checkpoint(folder / name), load_checkpoint(straight / name)
        assert ours.record.epoch == theirs.record.epoch, name
        same(theirs.model.state_dict(), ours.model.state_dict(), name)
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    assert [row["epoch"] for row in rows] == [1, 2, 3]
    assert not list(folder.glob(".*.partial"))  # the killed run's temporary files went with the rerun


@pytest.mark.parametrize(
    ("kill_at", "then"),
    [
        ("advance:prepare training", "rerun"),  # while the training samples are prepared: no run.json yet
        ("start:epoch 1", "rerun"),  # run.json and the log written, no checkpoint
        ("start:epoch 1", "resume"),
        ("rename:state.pt:1", "rerun"),  # last.pt and best.pt of epoch 1 written, not its state.pt
    ],
)
def test_a_run_killed_before_its_first_state_is_restarted_in_place(three_drives, straight, tmp_path, kill_at, then):
    out = tmp_path / "run"
    killed_run(three_drives, out, config_(), kill_at)
    assert not (out / "state.pt").exists()
    assert (out / "run.json").exists() == (kill_at != "advance:prepare training")
    assert (out / "last.pt").exists() == kill_at.startswith("rename")

    summary = train(three_drives.labels, three_drives.flow, out, config_(), resume=then == "resume")
    assert summary.status == "completed" and summary.epochs_done == 3
    assert_same_run(out, straight)
    log = (out / "log.txt").read_text()
    assert ("restarted" in log) == (kill_at != "advance:prepare training")


def test_a_run_stopped_before_its_first_state_refuses_other_options(three_drives, tmp_path):
    out = tmp_path / "run"
    killed_run(three_drives, out, config_(), "start:epoch 1")
    with pytest.raises(ConfigError, match=r"holds a run stopped before its first epoch, .*\(changed: lr\)"):
        train(three_drives.labels, three_drives.flow, out, config_().with_changes(lr=1e-2))
    with pytest.raises(ConfigError, match="changed: epochs"):
        train(three_drives.labels, three_drives.flow, out, config_().with_changes(epochs=4), resume=True)


@pytest.mark.parametrize(
    ("kill_at", "state_epochs", "last_epoch"),
    [
        ("write:last.pt:2", 1, 1),  # half of epoch 2's last.pt written: the previous one stands
        ("write:state.pt:2", 1, 2),  # last.pt and best.pt of epoch 2 whole, its state half-written
        ("rename:state.pt:2", 1, 2),  # epoch 2's state whole but not in place: best.pt is ahead of it
        ("rename:state.pt:3", 2, 3),  # the last epoch
    ],
)
def test_a_run_killed_while_saving_resumes_from_its_last_complete_state(
    three_drives, straight, tmp_path, kill_at, state_epochs, last_epoch
):
    best_epoch = best_after(straight, last_epoch)
    out = tmp_path / "run"
    killed_run(three_drives, out, config_(), kill_at)
    assert list(out.glob(f".{kill_at.split(':')[1]}.*.partial"))  # the kill did hit the save
    assert load_state(out / "state.pt")["epochs_done"] == state_epochs  # every file there is complete
    assert load_checkpoint(out / "last.pt").record.epoch == last_epoch
    assert load_checkpoint(out / "best.pt").record.epoch == best_epoch
    with pytest.raises(ConfigError, match="already holds a run"):
        train(three_drives.labels, three_drives.flow, out, config_())

    summary = train(three_drives.labels, three_drives.flow, out, config_(), resume=True)
    assert summary.status == "completed" and summary.best.epoch == best_after(straight, 3)
    assert_same_run(out, straight)
    if best_epoch > state_epochs:
        assert "that epoch is redone as the best" in (out / "log.txt").read_text()


def needed_mb(line: str) -> float:
    """The space the error line says the output needs, in MB."""
    found = re.search(r"it needs about ([0-9.]+) MB", line)
    assert found, line
    return float(found.group(1))


def _grow(folder: Path, size: str) -> None:
    result = subprocess.run(["mount", "-o", f"remount,size={size}", str(folder)], capture_output=True, text=True)
    if result.returncode:
        pytest.skip(f"cannot grow the test file system: {result.stderr.strip()[:100]}")


def test_a_full_disk_before_the_first_checkpoint_is_one_error_and_the_rerun_finishes(three_drives, straight):
    checkpoint_mb = (straight / "last.pt").stat().st_size / 1e6
    with small_filesystem(1 << 20) as fs:  # room for run.json and the log, not for a checkpoint
        out = fs / "run"
        with pytest.raises(InputError) as error:
            train(three_drives.labels, three_drives.flow, out, config_())
        line = error.value.one_line()
        assert line.startswith(f"{out / 'last.pt'}: cannot write the output: no space left on the device")
        assert needed_mb(line) == pytest.approx(checkpoint_mb, rel=0.05)
        written = sorted(p.name for p in out.iterdir())
        assert written == [".lock", "config.toml", "log.txt", "run.json"]  # nothing half-written

        _grow(fs, "128m")
        summary = train(three_drives.labels, three_drives.flow, out, config_())  # the same command, restarted
        assert summary.status == "completed"
        assert_same_run(out, straight)


def test_a_full_disk_while_saving_the_state_keeps_the_last_complete_one_to_resume(three_drives, straight):
    sizes = {p.name: p.stat().st_size for p in straight.iterdir()}
    room = sum(sizes.values()) + sizes["last.pt"] + (1 << 20)  # epoch 1 whole; not epoch 2's state beside it
    with small_filesystem(room) as fs:
        out = fs / "run"
        with pytest.raises(InputError) as error:
            train(three_drives.labels, three_drives.flow, out, config_())
        line = error.value.one_line()
        assert line.startswith(f"{out / 'state.pt'}: cannot write the output: no space left on the device")
        assert needed_mb(line) == pytest.approx(sizes["state.pt"] / 1e6, rel=0.05)
        assert load_state(out / "state.pt")["epochs_done"] == 1 and not list(out.glob(".*.partial"))

        _grow(fs, "128m")
        summary = train(three_drives.labels, three_drives.flow, out, config_(), resume=True)
        assert summary.status == "completed"
        assert_same_run(out, straight)


def test_resuming_a_folder_that_holds_no_run_creates_nothing(three_drives, tmp_path):
    with pytest.raises(InputError, match=r"no run\.json"):
        train(three_drives.labels, three_drives.flow, tmp_path / "nothing", config_(), resume=True)
    assert not (tmp_path / "nothing").exists()
    (tmp_path / "file").write_text("not a run")
    with pytest.raises(InputError, match="a file, not a run folder"):
        train(three_drives.labels, three_drives.flow, tmp_path / "file", config_(), resume=True)
    with pytest.raises(InputError, match="the run folder is an existing file"):
        train(three_drives.labels, three_drives.flow, tmp_path / "file", config_())


def test_a_damaged_state_is_one_error_saying_what_to_do(three_drives, straight, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    for name in ("run.json", "state.pt"):
        (out / name).write_bytes((straight / name).read_bytes())
    with open(out / "state.pt", "r+b") as f:
        f.truncate(1000)
    with pytest.raises(InputError, match=r"not a readable training state .*damaged afterwards"):
        train(three_drives.labels, three_drives.flow, out, config_(), resume=True)
