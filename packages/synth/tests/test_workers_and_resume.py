"""Drives in parallel write the same bytes as one process; a killed run is finished by its rerun; one writer at a time.

Kills are real where they can be (kill -9 of the run, SIGKILL of one worker),
in a child process so that a hang fails the test through its timeout instead
of hanging the session.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bevmod_core.errors import BevmodError, ConfigError, InputError
from bevmod_synth import SynthConfig, generate
from bevmod_synth.generate import drive_name

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

# every sensor and the flow, so that every file kind is compared
SMALL = SynthConfig(drives=3, frames=4, seed=5, image_size=(96, 32), write_flow=True)
LONGER = SynthConfig(drives=4, frames=10, seed=5, image_size=(96, 32))  # long enough to be caught mid-drive
HANG_GUARD_S = 300  # a run that has not ended by then hangs: the test fails instead of the session waiting


class Recorder:
    """A `Progress` that remembers, per drive, its total and the steps it advanced."""

    def __init__(self) -> None:
        self.totals: dict[str, int | None] = {}
        self.steps: dict[str, int] = {}
        self.logs: list[str] = []

    def start(self, key: str, description: str, total: int | None) -> None:
        self.totals[key] = total
        self.steps[key] = 0

    def advance(self, key: str, steps: int = 1) -> None:
        self.steps[key] += steps

    def log(self, message: str) -> None:
        self.logs.append(message)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """SMALL written by one process, the uninterrupted run everything else is compared with."""
    root = tmp_path_factory.mktemp("reference")
    generate(root, SMALL, workers=1)
    return root


def _python(script: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script), *args], capture_output=True, text=True, timeout=HANG_GUARD_S
    )


def test_two_workers_write_the_same_tree_as_one_with_the_same_progress(tmp_path, reference, digest):
    progress = Recorder()
    summary = generate(tmp_path, SMALL, progress, workers=2)
    assert summary.workers == 2
    assert digest(tmp_path) == digest(reference) and len(digest(reference)) > 50
    names = [drive_name(n) for n in SMALL.drive_numbers()]
    assert [d.name for d in summary.drives] == names, "the summary is in drive order, whichever finished first"
    assert progress.totals == dict.fromkeys(names, SMALL.frames) and progress.steps == dict.fromkeys(
        names, SMALL.frames
    )


def test_negative_workers_are_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ConfigError, match="workers must be >= 0") as error:
        generate(tmp_path / "out", SMALL, workers=-1)
    assert "\n" not in str(error.value) and not (tmp_path / "out").exists()


def test_a_rerun_removes_partial_drives_keeps_finished_ones_and_writes_the_rest(tmp_path, reference, digest):
    """What a kill leaves: one whole drive, one half-written (hidden), one not begun, a half-written calibration."""
    shutil.copytree(reference, tmp_path, dirs_exist_ok=True)
    date = tmp_path / "2011_09_26"
    half = date / f".{drive_name(2)}.partial"
    (date / drive_name(2)).rename(half)
    for png in sorted((half / "image_02" / "data").glob("*.png"))[2:]:
        png.unlink()
    (half / "ground_truth.json").unlink()
    shutil.rmtree(date / drive_name(3))
    (date / ".calib_cam_to_cam.txt.12345.partial").write_text("calib_time: 09-Jan-2012")

    progress = Recorder()
    summary = generate(tmp_path, SMALL, progress)
    assert [d.kept for d in summary.drives] == [True, False, False]
    assert [d.name for d in summary.written] == [drive_name(2), drive_name(3)]
    assert any("keeping 1 drives" in line for line in progress.logs)
    assert digest(tmp_path) == digest(reference), "the finished job is the uninterrupted run, byte for byte"


def test_a_run_killed_with_minus_9_is_finished_by_its_rerun(tmp_path, reference, digest):
    """Kill the run itself (its workers leave with it) while a drive is half-written, then rerun."""
    out = tmp_path / "out"
    script = f"""
        import sys
        from bevmod_synth import SynthConfig, generate
        generate(sys.argv[1], SynthConfig(**{SMALL.to_dict() | {"image_size": SMALL.image_size}!r}), workers=2)
    """
    run = subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), str(out)], start_new_session=True)
    date = out / "2011_09_26"
    deadline = time.monotonic() + HANG_GUARD_S
    while not (date / f".{drive_name(2)}.partial").exists() and run.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert run.poll() is None, "the run ended before it could be killed mid-drive"
    run.kill()
    run.wait(timeout=60)
    _wait_for_group_to_leave(run.pid)  # the workers' parent watchdog ends them
    assert list(date.glob(".*.partial")), "the kill left a half-written drive"
    assert not all((date / drive_name(n) / "ground_truth.json").exists() for n in SMALL.drive_numbers())

    summary = generate(out, SMALL, workers=2)
    assert len(summary.drives) == 3 and not list((out / "2011_09_26").glob(".*"))
    assert digest(out) == digest(reference)


def _wait_for_group_to_leave(group: int) -> None:
    """Until no live process is left in the process group (zombies aside); fails if they linger."""
    if not Path("/proc/self/stat").exists():
        pytest.skip("needs /proc to see the workers")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        alive = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == group and fields[0] != "Z":
                alive.append(stat.parent.name)
        if not alive:
            return
        time.sleep(0.05)
    pytest.fail(f"worker processes {alive} outlived their killed parent")


def test_a_worker_killed_by_the_os_is_one_line_naming_its_drive(tmp_path, digest):
    """SIGKILL one of two busy workers: the run ends with one line naming the drive that worker was writing."""
    script = """
        import multiprocessing, os, signal, sys
        from bevmod_core.errors import BevmodError
        from bevmod_synth import SynthConfig, generate

        class KillOneWorker:
            # once two drives are under way at the same time, SIGKILL one worker, as the OOM killer would
            def __init__(self):
                self.steps, self.totals, self.killed = {}, {}, False
            def start(self, key, description, total):
                self.steps[key], self.totals[key] = 0, total
            def advance(self, key, steps=1):
                self.steps[key] += steps
                busy = [k for k, n in self.steps.items() if 0 < n < self.totals[k]]
                if len(busy) == 2 and not self.killed:
                    os.kill(multiprocessing.active_children()[0].pid, signal.SIGKILL)
                    self.killed = True
            def log(self, message):
                pass

        if __name__ == "__main__":
            config = SynthConfig(drives=4, frames=10, seed=5, image_size=(96, 32))
            progress = KillOneWorker()
            try:
                generate(sys.argv[1], config, progress, workers=2)
            except BevmodError as exc:
                print("ERROR", exc.one_line())
                print("BUSY", " ".join(k for k, n in progress.steps.items() if 0 < n < progress.totals[k]))
            else:
                print("FINISHED", progress.killed)
    """
    script_file = tmp_path / "kill_one_worker.py"
    script_file.write_text(textwrap.dedent(script))
    result = subprocess.run(
        [sys.executable, str(script_file), str(tmp_path / "out")], capture_output=True, text=True, timeout=HANG_GUARD_S
    )
    lines = dict(line.split(" ", 1) for line in result.stdout.strip().splitlines())
    assert "ERROR" in lines, result.stdout + result.stderr
    error = lines["ERROR"]
    killed = "a worker process died (killed by SIGKILL: the out-of-memory killer, or kill -9) while writing this drive"
    assert killed in error and "--workers" in error
    named = [name for name in lines["BUSY"].split() if name in error]
    assert len(named) == 1, f"exactly one of the busy drives is named: {error}"
    assert not (tmp_path / "out" / "2011_09_26" / named[0]).exists()

    summary = generate(tmp_path / "out", LONGER, workers=2)  # the rerun finishes the job
    assert [d.frames for d in summary.drives] == [10] * 4 and not list((tmp_path / "out" / "2011_09_26").glob(".*"))
    complete = tmp_path / "complete"
    generate(complete, LONGER, workers=1)
    assert digest(tmp_path / "out") == digest(complete)


def test_a_second_run_into_the_same_folder_is_refused_while_the_first_goes_on(tmp_path, reference, digest):
    out = tmp_path / "out"
    script = f"""
        import sys
        from bevmod_synth import SynthConfig, generate
        generate(sys.argv[1], SynthConfig(**{SMALL.to_dict() | {"image_size": SMALL.image_size}!r}), workers=1)
    """
    first = subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), str(out)])
    partial = out / "2011_09_26" / f".{drive_name(1)}.partial"
    deadline = time.monotonic() + HANG_GUARD_S
    while not partial.exists() and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert first.poll() is None, "the first run ended before the second could start beside it"
    with pytest.raises(InputError, match="another `bevmod synth` is writing this output") as error:
        generate(out, SMALL)
    assert "\n" not in str(error.value)
    assert first.wait(timeout=HANG_GUARD_S) == 0
    assert digest(out) == digest(reference), "the second run did not disturb the first"


def test_a_drive_not_made_by_synth_or_made_otherwise_needs_overwrite(tmp_path):
    config = SynthConfig(drives=2, frames=2, image_size=(32, 16), write_velodyne=False)
    foreign = tmp_path / "2011_09_26" / drive_name(2)
    (foreign / "image_02").mkdir(parents=True)
    with pytest.raises(InputError, match="not made by bevmod synth") as error:
        generate(tmp_path, config)
    assert str(foreign) in str(error.value) and "--overwrite" in str(error.value)
    assert not (tmp_path / "2011_09_26" / drive_name(1)).exists(), "nothing is written before the refusal"

    shutil.rmtree(foreign)
    generate(tmp_path, config)
    truth = foreign / "ground_truth.json"
    made = json.loads(truth.read_text())
    made["provenance"]["versions"]["numpy"] = "0.0.1"  # as if written by another numpy: its bytes may differ
    truth.write_text(json.dumps(made))
    with pytest.raises(BevmodError, match=r"made by other versions \(numpy 0.0.1 -> "):
        generate(tmp_path, config)
    summary = generate(tmp_path, config, overwrite=True)
    assert not any(d.kept for d in summary.drives)
    assert json.loads(truth.read_text())["provenance"]["versions"]["numpy"] != "0.0.1"


def test_workers_are_the_usable_cpus_by_default_and_never_more_than_the_drives(tmp_path):
    one = generate(tmp_path / "one", SynthConfig(drives=1, frames=2, image_size=(32, 16), write_velodyne=False))
    assert one.workers == 1
    two = generate(tmp_path / "two", SynthConfig(drives=2, frames=2, image_size=(32, 16), write_velodyne=False))
    assert two.workers == min(len(os.sched_getaffinity(0)), 2)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_full_disk_is_one_line_naming_the_output_and_leaves_no_drive_half_written(workers):
    from bevmod_core.testing import small_filesystem

    config = SynthConfig(drives=2, frames=8, seed=5, image_size=(248, 75))  # Velodyne scans of about 0.5 MB each
    with small_filesystem(1 << 20) as disk:
        with pytest.raises(InputError, match="no space left on the device") as caught:
            generate(disk / "kitti", config, workers=workers)
        assert "\n" not in str(caught.value) and str(disk / "kitti") in str(caught.value)
        assert not list((disk / "kitti").rglob("ground_truth.json"))  # no drive looks complete
        assert not list((disk / "kitti").rglob("*.partial"))  # nor is a partial one left taking the space
