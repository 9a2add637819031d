"""What a kill, a damaged part, a second writer, a full disk or a bad --out leads to (the promises in the README):
one clear line, nothing a later stage takes as complete, and a rerun that reuses every finished drive."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bevmod_core.errors import BevmodError, ConfigError, InputError
from bevmod_core.labels import LabelsReader
from bevmod_core.parts import PartsFolder
from bevmod_core.progress import NullProgress
from bevmod_core.testing import normalised_mcap, small_filesystem
from bevmod_label import label_kitti

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

DRIVE = "2011_09_26_drive_0001_sync"
RUN = textwrap.dedent(
    """
    import sys
    from bevmod_core.errors import BevmodError
    from bevmod_label import label_kitti
    try:
        label_kitti(sys.argv[1], sys.argv[2], workers=2)
    except BevmodError as exc:
        print(f"error: {exc.one_line()}", file=sys.stderr)
        sys.exit(1)
    """
)
PARTIAL = re.compile(r"^\.(?P<drive>.+?_sync)\..*\.(?P<pid>\d+)\.partial$")


class Logged(NullProgress):
    def __init__(self) -> None:
        self.lines: list[str] = []

    def log(self, message: str) -> None:
        self.lines.append(message)


def normalised(path: Path) -> bytes:
    """The file's bytes with its creation time blanked: the one field that differs between two identical runs."""
    return normalised_mcap(path)


def finished_parts(out: Path) -> list[str]:
    parts = out.with_name(out.name + ".parts")
    return sorted(p.name for p in parts.glob("*.mcap")) if parts.is_dir() else []


def partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.partial"))


@pytest.fixture(scope="module")
def long_drives(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three copies of one synthetic drive of 40 frames with scans: each takes about a second to label."""
    import shutil

    from bevmod_synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("long") / "kitti"
    generate(root, SynthConfig(drives=1, frames=40, seed=9, image_size=(310, 94)))
    date = root / "2011_09_26"
    for number in range(2, 4):
        shutil.copytree(date / DRIVE, date / f"2011_09_26_drive_{number:04d}_sync")
    return root


def start(root: Path, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", RUN, str(root), str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def wait_for_a_worker_mid_drive(process: subprocess.Popen[str], out: Path, finished: int) -> tuple[int, str]:
    """(pid, drive) of a worker writing a part, once ``finished`` parts are done; the workers are the run's children."""
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        if len(finished_parts(out)) >= finished:
            for name in partials(parts):
                match = PARTIAL.match(name)
                if match and _parent(int(match["pid"])) == process.pid:
                    return int(match["pid"]), match["drive"]
        time.sleep(0.005)
    raise AssertionError("no worker was seen writing a part")


def _parent(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers through /proc")


@needs_proc
def test_kill_9_of_a_worker_is_one_line_naming_its_drive_and_the_rerun_reuses_the_finished_parts(long_drives, tmp_path):
    out = tmp_path / "labels.mcap"
    process = start(long_drives, out)
    pid, drive = wait_for_a_worker_mid_drive(process, out, finished=1)
    os.kill(pid, signal.SIGKILL)
    _, stderr = process.communicate(timeout=120)  # a Pool would wait here for ever
    assert process.returncode == 1, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert f"{drive}: a worker process died (killed by SIGKILL" in lines[0] and "while labelling this drive" in lines[0]
    assert lines[0].count("_sync") == 1  # the other worker, ended by the executor, is not blamed
    assert "labels.mcap.parts/ and reused by a rerun" in lines[0]
    assert not out.exists()
    kept = finished_parts(out)
    assert kept
    # The killed worker's drive is relabelled, unless the kill came in the instant after its part was complete
    # (renamed into place, not yet reported): a finished part is whole, and reused like the others.
    killed_drive_finished = any(name.startswith(drive + ".") for name in kept)

    log = Logged()
    summary = label_kitti(long_drives, out, workers=2, progress=log)
    assert sorted(summary.reused) == sorted(name.split(".")[0] for name in kept)
    assert (drive in summary.reused) == killed_drive_finished and len(summary.drives) == 3
    assert any("reused the finished parts of" in line for line in log.lines)
    assert not out.with_name("labels.mcap.parts").exists() and partials(tmp_path) == []
    clean = label_kitti(long_drives, tmp_path / "clean.mcap", workers=2)
    assert summary.artifact_id == clean.artifact_id
    assert normalised(out) == normalised(tmp_path / "clean.mcap")


@needs_proc
def test_workers_leave_when_the_parent_is_killed(long_drives, tmp_path):
    out = tmp_path / "labels.mcap"
    process = start(long_drives, out)
    pid, _ = wait_for_a_worker_mid_drive(process, out, finished=0)
    process.kill()
    process.communicate(timeout=60)
    deadline = time.monotonic() + 60
    while Path(f"/proc/{pid}").exists() and _parent(pid) is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _parent(pid) is None or not Path(f"/proc/{pid}").exists(), "the worker outlived its parent"
    assert not [n for n in partials(tmp_path) if n.endswith(f".{pid}.partial")]  # it removed its temporary part


def test_a_damaged_part_is_discarded_said_in_the_log_and_done_again(synth_copy, tmp_path):
    from bevmod_core.shards import Shard

    root = synth_copy()
    out = tmp_path / "labels.mcap"
    label_kitti(root, out, shard=Shard(1, 2))
    (part,) = finished_parts(out)
    path = out.with_name("labels.mcap.parts") / part
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    log = Logged()
    summary = label_kitti(root, out, progress=log)
    assert summary.reused == []
    assert any(f"discarding part {path}: its bytes do not match" in line for line in log.lines), log.lines
    clean = label_kitti(root, tmp_path / "clean.mcap")
    assert normalised(out) == normalised(tmp_path / "clean.mcap") and summary.artifact_id == clean.artifact_id


def test_a_part_without_its_checksum_record_is_not_reused(synth_copy, tmp_path):
    from bevmod_core.shards import Shard

    root = synth_copy()
    out = tmp_path / "labels.mcap"
    label_kitti(root, out, shard=Shard(2, 2))
    (part,) = finished_parts(out)
    (out.with_name("labels.mcap.parts") / (part + ".sha256")).unlink()
    log = Logged()
    assert label_kitti(root, out, progress=log).reused == []
    assert any("it has no checksum record" in line for line in log.lines)


def test_a_changed_configuration_never_reuses_a_part(synth_copy, tmp_path):
    from bevmod_core.grid import BEVGrid
    from bevmod_core.shards import Shard
    from bevmod_label import LabelConfig

    root = synth_copy()
    out = tmp_path / "labels.mcap"
    label_kitti(root, out, shard=Shard(1, 2))
    other = LabelConfig(grid=BEVGrid(cell=0.5))
    summary = label_kitti(root, out, other)
    assert summary.reused == []
    with LabelsReader(out) as labels:
        assert labels.grid.cell == 0.5


def test_a_second_writer_on_the_same_output_is_refused(sample_copy, tmp_path):
    out = tmp_path / "labels.mcap"
    with PartsFolder(out, "label"), pytest.raises(InputError) as caught:
        label_kitti(sample_copy, out)
    assert (
        caught.value.one_line()
        == f"{out}: another `bevmod label` is writing this output (wait for it, or choose another output)"
    )
    label_kitti(sample_copy, out)  # the lock goes with its holder
    assert out.exists()


def test_shards_run_side_by_side_but_never_beside_the_merge(sample_copy, tmp_path):
    from bevmod_core.shards import Shard

    out = tmp_path / "labels.mcap"
    with PartsFolder(out, "label", lock_name=Shard(1, 2).lock_name):
        label_kitti(sample_copy, out, shard=Shard(2, 2))  # the other shard: fine
        with pytest.raises(InputError, match="another `bevmod label` is writing this output"):
            label_kitti(sample_copy, out, shard=Shard(1, 2))  # the same shard twice
        with pytest.raises(InputError, match="another `bevmod label` is writing this output"):
            label_kitti(sample_copy, out)  # the merge while a shard runs
    with PartsFolder(out, "label"), pytest.raises(InputError, match="another `bevmod label`"):
        label_kitti(sample_copy, out, shard=Shard(1, 2))  # a shard while the merge runs


@pytest.mark.parametrize("workers", [-1, 0, 2.5])
def test_workers_below_one_are_refused(sample_copy, tmp_path, workers):
    with pytest.raises(ConfigError, match="workers must be a whole number >= 1"):
        label_kitti(sample_copy, tmp_path / "x.mcap", workers=workers)
    assert list(tmp_path.glob("x.mcap*")) == []


def test_an_output_that_is_a_folder_or_under_a_file_is_one_line(sample_copy, tmp_path):
    (tmp_path / "folder.mcap").mkdir()
    with pytest.raises(InputError, match="output path is a folder"):
        label_kitti(sample_copy, tmp_path / "folder.mcap")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="existing file, not a folder") as caught:
        label_kitti(sample_copy, tmp_path / "file" / "labels.mcap")
    assert str(tmp_path / "file") in caught.value.one_line()


def test_a_read_only_place_is_one_line(sample_copy):
    with small_filesystem(1 << 20) as fs:
        remount = subprocess.run(["mount", "-o", "remount,ro", str(fs)], capture_output=True, text=True)
        if remount.returncode:
            pytest.skip(f"cannot remount the test file system read-only: {remount.stderr.strip()[:100]}")
        with pytest.raises(InputError) as caught:
            label_kitti(sample_copy, fs / "labels.mcap")
        line = caught.value.one_line()
        assert line == f"{fs}: the output folder is not writable (choose a writable output)"


def test_a_full_disk_while_labelling_is_one_line_and_leaves_nothing(sample_copy):
    with small_filesystem(256 << 10) as fs:  # the sample's part needs about 1 MB
        with pytest.raises(InputError) as caught:
            label_kitti(sample_copy, fs / "labels.mcap")
        line = caught.value.one_line()
        assert line.startswith(f"{fs / 'labels.mcap'}: cannot write the output: no space left on the device"), line
        assert re.search(r"it needs about [\d.]+ MB; [\d.]+ MB free", line), line
        assert list(fs.iterdir()) == []  # no output, no part, no temporary file


def test_a_full_disk_while_merging_keeps_the_part_and_a_rerun_finishes_with_room(sample_copy, tmp_path):
    with small_filesystem(1600 << 10) as fs:  # room for the part (about 1 MB), not for the output beside it
        out = fs / "labels.mcap"
        with pytest.raises(InputError, match="no space left on the device") as caught:
            label_kitti(sample_copy, out)
        assert str(out) in caught.value.one_line() and not out.exists()
        assert len(finished_parts(out)) == 1 and partials(fs) == []
        grow = subprocess.run(["mount", "-o", "remount,size=8m", str(fs)], capture_output=True, text=True)
        if grow.returncode:
            pytest.skip(f"cannot grow the test file system: {grow.stderr.strip()[:100]}")
        summary = label_kitti(sample_copy, out)
        assert summary.reused == [DRIVE] and list(fs.iterdir()) == [out]
        label_kitti(sample_copy, tmp_path / "clean.mcap")
        assert normalised(out) == normalised(tmp_path / "clean.mcap")


def test_a_bevmod_error_in_a_worker_keeps_its_one_line(two_drives, tmp_path):
    """Errors cross the process boundary as their one line, the --skip-invalid hint included."""
    data = two_drives / "2011_09_26" / "2011_09_26_drive_0002_sync" / "image_02" / "data" / "0000000002.png"
    data.write_bytes(data.read_bytes()[:-30])
    with pytest.raises(BevmodError) as caught:
        label_kitti(two_drives, tmp_path / "x.mcap", workers=2)
    assert caught.value.one_line() == (
        f"{data}: frame is a truncated PNG (it ends inside a chunk) (--skip-invalid labels the other drives)"
    )
