"""The cases of the reliability suite: does every stage keep its promises? Each through the `bevmod` command, in a
subprocess; test_promises.py runs each as a test (marked ``reliability`` and ``slow``)::

    pytest tests/reliability -m reliability                 # every case (about 10 minutes on 2 cores)
    pytest tests/reliability -m reliability -k train         # the cases whose stage or text holds "train"

It makes two small synthetic drives (`bevmod synth OUT --drives 2 --frames 8
--size 248x75`), labels them, computes their flow and trains a one-epoch
`tiny` run: the inputs every case starts from. Then, stage by stage: bad
inputs, bad options, damaged artifacts, kill -9 at a phase and the rerun or
resume, a full disk, a second run on the same output, an output that is a
file or on a read-only file system. A user error must be one line starting
with ``error:``, exit 1, no traceback; a killed or failed run must leave
nothing a later stage takes as complete, and its rerun (or ``--resume``) must
finish.

Full disks and read-only places are small tmpfs mounts (root, or a user
allowed to mount); where mounting is refused those cases are skipped, with
the reason. Seeing a run hold its lock reads /proc/locks (Linux).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from bevmod_core.testing import CannotMountError, tmpfs

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}  # small tensors on shared cores
TINY = ["--preset", "tiny", "--batch-size", "2", "--val-drives", "*_0002_sync", "--workers", "0"]
DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


class BrokenPromiseError(Exception):
    """The promise did not hold; the message says what happened instead."""


class CannotRunHereError(Exception):
    """The case cannot run on this machine; the message says why."""


def check(condition: bool, what: str) -> None:
    if not condition:
        raise BrokenPromiseError(what)


def command(*args: object) -> list[str]:
    return [sys.executable, "-m", "bevmod_cli", *map(str, args)]


def bevmod(*args: object, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=timeout, env=ENV)


def start(*args: object) -> subprocess.Popen[str]:
    return subprocess.Popen(command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def last_lines(text: str, n: int = 2) -> str:
    return " | ".join(text.strip().splitlines()[-n:])[-300:]


def succeeds(result: subprocess.CompletedProcess[str], what: str = "") -> subprocess.CompletedProcess[str]:
    check(result.returncode == 0, f"{what or 'the command'} exited {result.returncode}: {last_lines(result.stderr)}")
    return result


def one_line(result: subprocess.CompletedProcess[str], *needles: str) -> str:
    """The user error's line: exit 1, no traceback, one ``error:`` line and nothing after it, saying ``needles``."""
    check("Traceback" not in result.stderr, f"a traceback: {last_lines(result.stderr)}")
    check(result.returncode == 1, f"exit {result.returncode}, not 1: {last_lines(result.stderr)}")
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    check(len(errors) == 1, f"{len(errors)} error lines: {last_lines(result.stderr)}")
    check(result.stderr.strip().endswith(errors[0]), f"more after the error line: {last_lines(result.stderr)}")
    for needle in needles:
        check(needle in errors[0], f"the line does not say {needle!r}: {errors[0]}")
    return errors[0]


def wait_until(condition: Callable[[], bool], process: subprocess.Popen[str], what: str, timeout: float = 600) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if process.poll() is not None:
            raise BrokenPromiseError(f"the run ended (exit {process.returncode}) before {what}")
        check(time.monotonic() < deadline, f"no {what} within {timeout:.0f} s")
        time.sleep(0.002)


def kill(process: subprocess.Popen[str]) -> None:
    os.kill(process.pid, signal.SIGKILL)
    process.communicate()


def lock_holders(folder: Path) -> bool:
    """Whether a process holds a flock on a file in ``folder`` (or on ``folder``'s own lock files beside it)."""
    if not Path("/proc/locks").exists():
        raise CannotRunHereError("no /proc/locks to see that the first run holds its lock")
    candidates = [p for p in folder.parent.glob(f"{folder.name}*") if p.exists()]
    inodes = set()
    for place in candidates:
        files = [place, *place.rglob("*")] if place.is_dir() else [place]
        inodes |= {f":{p.stat().st_ino} " for p in files if p.is_file()}
    return any(inode in line for line in Path("/proc/locks").read_text().splitlines() for inode in inodes)


@contextlib.contextmanager
def small_disk(size_bytes: int, read_only: bool = False) -> Iterator[Path]:
    """A tmpfs of ``size_bytes`` on a fresh folder (read-only if asked); CannotRunHereError where mounting is refused."""
    try:
        with tmpfs(size_bytes, read_only, prefix="bevmod-reliability-disk-") as folder:
            yield folder
    except CannotMountError as exc:
        raise CannotRunHereError(str(exc)) from None


def grow(disk: Path, size: str) -> None:
    subprocess.run(["mount", "-o", f"remount,size={size}", str(disk)], check=True, capture_output=True)


def tree_digest(root: Path, skip_suffixes: tuple[str, ...] = (".json",)) -> dict[str, str]:
    """sha256 of every file under ``root`` by relative path (hidden files and ``skip_suffixes`` aside)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.name.startswith(".") and p.suffix not in skip_suffixes
    }


def flow_fields(path: Path) -> dict[str, bytes]:
    """Every dataset of a flow cache, as bytes: two caches with the same fields compare equal."""
    import h5py

    fields: dict[str, bytes] = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: fields.__setitem__(name, obj[()].tobytes()) if isinstance(obj, h5py.Dataset) else None
        )
    return fields


def truncated_copy(source: Path, target: Path, keep: float = 0.5) -> Path:
    data = source.read_bytes()
    target.write_bytes(data[: int(len(data) * keep)])
    return target


class Trap:
    """Unpickling it runs a command: a checkpoint that must never be executed."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):  # type: ignore[override]
        return (os.system, (f"touch {self.marker}",))


def malicious_checkpoint(path: Path, marker: Path) -> Path:
    import torch

    torch.save({"format": "bevmod.model-checkpoint/2", "state_dict": {}, "trap": Trap(marker)}, path)
    return path


@dataclass
class Work:
    """The inputs every case starts from, made once by `setup`, and a fresh folder per case."""

    root: Path
    number: int = 0

    @property
    def kitti(self) -> Path:
        return self.root / "kitti"

    @property
    def labels(self) -> Path:
        return self.root / "labels.mcap"

    @property
    def other_labels(self) -> Path:  # of drive 0001 only: flow.h5 was not made from it
        return self.root / "labels-0001.mcap"

    @property
    def flow(self) -> Path:
        return self.root / "flow.h5"

    @property
    def checkpoint(self) -> Path:
        return self.root / "run" / "best.pt"

    def folder(self) -> Path:
        self.number += 1
        path = self.root / "cases" / f"{self.number:03d}"
        path.mkdir(parents=True)
        return path

    def train(self, out: Path, epochs: int = 1, *more: object) -> list[object]:
        return ["train", self.labels, self.flow, "--out", out, *TINY, "--epochs", epochs, *more]

    def resume(self, run: Path) -> list[object]:
        return ["train", self.labels, self.flow, "--resume", run, "--workers", "0"]

    def eval(self, out: Path, checkpoint: Path | None = None, labels: Path | None = None) -> list[object]:
        ckpt, labels_ = checkpoint or self.checkpoint, labels or self.labels
        return ["eval", ckpt, "--labels", labels_, "--flow", self.flow, "--out", out]

    def predict(self, out: Path, source: Path | None = None, checkpoint: Path | None = None) -> list[object]:
        return ["predict", checkpoint or self.checkpoint, source or self.labels, "--out", out]


def setup(work: Work) -> None:
    """The inputs, by the commands; with --keep, those a previous invocation made are kept."""
    steps = [
        (work.kitti, ["synth", work.kitti, "--drives", 2, "--frames", 8, "--size", "248x75"]),
        (work.labels, ["label", work.kitti, "--out", work.labels, "--workers", 1]),
        (work.flow, ["flow", work.labels, "--out", work.flow, "--workers", 1]),
        (work.checkpoint, work.train(work.root / "run")),
        (
            work.other_labels,
            ["label", work.kitti, "--out", work.other_labels, "--drives", "*_0001_sync", "--workers", 1],
        ),
    ]
    shutil.rmtree(work.root / "cases", ignore_errors=True)
    for made, step in steps:
        if made.exists():
            continue
        result = bevmod(*step)
        if result.returncode:
            raise RuntimeError(f"setup failed: bevmod {' '.join(map(str, step))}: {last_lines(result.stderr, 5)}")


CASES: list[tuple[str, str, Callable[[Work], None]]] = []


def case(stage: str, text: str) -> Callable[[Callable[[Work], None]], Callable[[Work], None]]:
    def register(fn: Callable[[Work], None]) -> Callable[[Work], None]:
        CASES.append((stage, text, fn))
        return fn

    return register


# Stage-independent cases, made once for every stage that writes an output folder or file.
def second_writer(stage: str, args: Callable[[Work, Path], list[object]], out_name: str) -> None:
    @case(stage, "a second run on the same output while the first runs: one line; the first finishes")
    def _(work: Work) -> None:
        out = work.folder() / out_name
        first = start(*args(work, out))
        try:
            wait_until(lambda: lock_holders(out), first, "it held its lock")
            os.kill(first.pid, signal.SIGSTOP)  # hold it there while the second one tries
            one_line(bevmod(*args(work, out)), f"another `bevmod {stage}` is writing this output")
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(first.pid, signal.SIGCONT)
        _, stderr = first.communicate(timeout=900)
        check(first.returncode == 0, f"the first run exited {first.returncode}: {last_lines(stderr)}")


def file_in_the_way(stage: str, args: Callable[[Work, Path], list[object]], *needles: str) -> None:
    @case(stage, "--out an existing file: one line, the file untouched")
    def _(work: Work) -> None:
        taken = work.folder() / "taken"
        taken.write_text("mine")
        one_line(bevmod(*args(work, taken)), *needles)
        check(taken.read_text() == "mine", "the file was changed")


def misplaced_output(stage: str, args: Callable[[Work, Path], list[object]], out_name: str) -> None:
    @case(stage, "--out on a read-only file system: one line")
    def _(work: Work) -> None:
        with small_disk(1 << 20, read_only=True) as disk:
            line = one_line(bevmod(*args(work, disk / out_name)))
            check("read-only" in line or "not writable" in line, f"the line does not say why: {line}")


def full_disk(
    stage: str,
    args: Callable[[Work, Path], list[object]],
    out_name: str,
    size: int,
    complete: tuple[str, ...],
    needed: bool = True,
) -> None:
    @case(
        stage,
        f"a full disk ({size >> 10} KB): one line naming the output{' and the space needed' if needed else ''}; nothing complete-looking left",
    )
    def _(work: Work) -> None:
        with small_disk(size) as disk:
            out = disk / out_name
            line = one_line(bevmod(*args(work, out)), f"{out}", "no space left on the device")
            if needed:
                check("it needs about" in line, f"the line does not say the space needed: {line}")
            left = [name for name in complete if list(disk.rglob(name))]
            check(not left, f"left {', '.join(left)} on the full disk")
            partial = [str(p) for p in disk.rglob("*.partial")]
            check(not partial, f"left temporary files {partial}")


# --- synth -------------------------------------------------------------------------------------------------


def synth_args(work: Work, out: Path) -> list[object]:
    return ["synth", out, "--drives", 2, "--frames", 8, "--size", "248x75"]


@case("synth", "bad options (--drives 0, --size big): one line each")
def _(work: Work) -> None:
    out = work.folder() / "kitti"
    one_line(bevmod("synth", out, "--drives", 0))
    one_line(bevmod("synth", out, "--size", "big"))


@case("synth", "kill -9 while writing, then the same command: the drives of an uninterrupted run, byte for byte")
def _(work: Work) -> None:
    out = work.folder() / "kitti"
    first = start(*synth_args(work, out))
    wait_until(lambda: any(p.is_file() for p in out.rglob("*.png")), first, "the first frame was written")
    kill(first)
    succeeds(bevmod(*synth_args(work, out)), "the rerun")
    check(tree_digest(out) == tree_digest(work.kitti), "the rerun's drives differ from the uninterrupted run's")


file_in_the_way("synth", synth_args)
second_writer("synth", synth_args, "kitti")
misplaced_output("synth", synth_args, "kitti")
full_disk("synth", synth_args, "kitti", 1 << 20, ("ground_truth.json",), needed=False)


# --- label -------------------------------------------------------------------------------------------------


def label_args(work: Work, out: Path) -> list[object]:
    return ["label", work.kitti, "--out", out, "--workers", 1]


def kitti_copy(work: Work) -> Path:
    root = work.folder() / "kitti"
    shutil.copytree(work.kitti, root, ignore=shutil.ignore_patterns(".*"))
    return root


@case("label", "a KITTI root that does not exist, --workers -1: one line each")
def _(work: Work) -> None:
    folder = work.folder()
    one_line(bevmod("label", folder / "nowhere", "--out", folder / "l.mcap"), "nowhere")
    one_line(bevmod("label", work.kitti, "--out", folder / "l.mcap", "--workers", "-1"))


@case("label", "a NaN yaw in one OXTS packet: one line naming the file")
def _(work: Work) -> None:
    root = kitti_copy(work)
    packet = root / DRIVE / "oxts" / "data" / "0000000003.txt"
    values = packet.read_text().split()
    values[5] = "nan"
    packet.write_text(" ".join(values) + "\n")
    one_line(bevmod("label", root, "--out", root.parent / "l.mcap", "--workers", 1), "0000000003.txt")
    check(not (root.parent / "l.mcap").exists(), "an output was written")


@case("label", "a zero-byte frame and random bytes named .png: one line each, naming the PNG")
def _(work: Work) -> None:
    root = kitti_copy(work)
    frame = root / DRIVE / "image_02" / "data" / "0000000002.png"
    frame.write_bytes(b"")
    one_line(bevmod("label", root, "--out", root.parent / "l.mcap", "--workers", 1), "0000000002.png")
    frame.write_bytes(os.urandom(5000))
    one_line(bevmod("label", root, "--out", root.parent / "l.mcap", "--workers", 1), "0000000002.png")


@case("label", "--out an existing folder: one line")
def _(work: Work) -> None:
    one_line(bevmod(*label_args(work, work.folder())))


@case("label", "kill -9 while labelling, then the same command: the labels of an uninterrupted run")
def _(work: Work) -> None:
    out = work.folder() / "labels.mcap"
    first = start(*label_args(work, out))
    wait_until(lambda: Path(f"{out}.parts").exists(), first, "its parts folder was made")
    kill(first)
    check(not out.exists(), "the killed run left an output")
    succeeds(bevmod(*label_args(work, out)), "the rerun")
    ours, theirs = labels_id(out), labels_id(work.labels)
    check(ours == theirs, f"artifact_id {ours} differs from the uninterrupted run's {theirs}")


def labels_id(path: Path) -> str:
    import json

    described = json.loads(succeeds(bevmod("info", path, "--json")).stdout)
    return described["metadata"]["bevmod.dataset"]["provenance"]["artifact_id"]


second_writer("label", label_args, "labels.mcap")
misplaced_output("label", label_args, "labels.mcap")
full_disk("label", label_args, "labels.mcap", 256 << 10, ("labels.mcap",))


# --- flow --------------------------------------------------------------------------------------------------


def flow_args(work: Work, out: Path) -> list[object]:
    return ["flow", work.labels, "--out", out, "--workers", 1]


@case("flow", "labels that do not exist, a file of random bytes named .mcap, --workers -1: one line each")
def _(work: Work) -> None:
    folder = work.folder()
    one_line(bevmod("flow", folder / "none.mcap", "--out", folder / "f.h5"), "none.mcap")
    garbage = folder / "garbage.mcap"
    garbage.write_bytes(os.urandom(4096))
    one_line(bevmod("flow", garbage, "--out", folder / "f.h5"), "garbage.mcap")
    one_line(bevmod(*flow_args(work, folder / "f.h5"), "--workers", "-1"))


@case("flow", "a truncated labels MCAP: one line from flow and from info")
def _(work: Work) -> None:
    damaged = truncated_copy(work.labels, work.folder() / "labels.mcap")
    one_line(bevmod("flow", damaged, "--out", damaged.parent / "f.h5"), "labels.mcap")
    one_line(bevmod("info", damaged), "labels.mcap")


@case("flow", "kill -9 while computing, then the same command: the fields of an uninterrupted run")
def _(work: Work) -> None:
    out = work.folder() / "flow.h5"
    first = start(*flow_args(work, out))
    wait_until(lambda: Path(f"{out}.parts").exists(), first, "its parts folder was made")
    kill(first)
    check(not out.exists(), "the killed run left an output")
    succeeds(bevmod(*flow_args(work, out)), "the rerun")
    ours, theirs = flow_fields(out), flow_fields(work.flow)
    check(ours.keys() == theirs.keys() and all(ours[k] == theirs[k] for k in ours), "the fields differ")


@case("flow", "a damaged field in the cache (no matching CRC): train and eval refuse it in one line")
def _(work: Work) -> None:
    import h5py
    import numpy as np

    damaged = work.folder() / "flow.h5"
    shutil.copy(work.flow, damaged)
    with h5py.File(damaged, "r+") as f:
        names: list[str] = []
        f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) and obj.ndim >= 3 else None)
        check(bool(names), "no flow field found in the cache")
        for name in names:  # every drive's, so that the drives eval scores (the validation drive) are damaged too
            field = f[name]
            field[...] = np.asarray(field[()]) + np.ones((), field.dtype)
    run = damaged.parent / "run"
    one_line(bevmod("train", work.labels, damaged, "--out", run, *TINY, "--epochs", 1), "damaged flow field")
    check(not (run / "last.pt").exists(), "the run wrote a checkpoint")
    one_line(
        bevmod("eval", work.checkpoint, "--labels", work.labels, "--flow", damaged, "--out", run.parent / "r"),
        "damaged flow field",
    )


@case("flow", "info on a truncated flow cache: one line")
def _(work: Work) -> None:
    one_line(bevmod("info", truncated_copy(work.flow, work.folder() / "flow.h5")), "flow.h5")


second_writer("flow", flow_args, "flow.h5")
misplaced_output("flow", flow_args, "flow.h5")
full_disk("flow", flow_args, "flow.h5", 64 << 10, ("flow.h5",))


# --- train -------------------------------------------------------------------------------------------------


def train_args(work: Work, out: Path) -> list[object]:
    return work.train(out)


@case("train", "bad options (--preset huge, an empty training split, --resume with --epochs): one line each")
def _(work: Work) -> None:
    out = work.folder() / "run"
    one_line(bevmod(*work.train(out), "--preset", "huge"), "preset 'huge'")
    one_line(
        bevmod("train", work.labels, work.flow, "--out", out, "--preset", "tiny", "--val-drives", "*"), "split is empty"
    )
    one_line(bevmod(*work.resume(work.root / "run"), "--epochs", 3), "--resume continues the run's own configuration")


@case("train", "labels the flow cache was not made from: one line")
def _(work: Work) -> None:
    out = work.folder() / "run"
    one_line(bevmod("train", work.other_labels, work.flow, "--out", out, *TINY, "--epochs", 1))


@case("train", "--out an existing file, --resume of a file: one line each, the file untouched")
def _(work: Work) -> None:
    taken = work.folder() / "taken"
    taken.write_text("mine")
    one_line(bevmod(*work.train(taken)), "is an existing file")
    one_line(bevmod(*work.resume(taken)), "not a training run")
    check(taken.read_text() == "mine", "the file was changed")


@case("train", "kill -9 before the first epoch ends, then the same command: it restarts in place and completes")
def _(work: Work) -> None:
    out = work.folder() / "run"
    first = start(*work.train(out))
    wait_until(lambda: (out / "run.json").exists(), first, "run.json was written")
    kill(first)
    check(not (out / "state.pt").exists(), "the killed run left a training state")
    result = succeeds(bevmod(*work.train(out)), "the rerun")
    check(result.stdout.startswith(f"completed: {out} after 1/1 epochs"), f"the rerun said {result.stdout[:100]!r}")
    check("restarted" in (out / "log.txt").read_text(), "the log does not say it restarted")


@case(
    "train",
    "kill -9 before the first epoch ends: other options are refused in one line; --resume starts it from epoch 0",
)
def _(work: Work) -> None:
    out = work.folder() / "run"
    first = start(*work.train(out))
    wait_until(lambda: (out / "run.json").exists(), first, "run.json was written")
    kill(first)
    one_line(bevmod(*work.train(out), "--lr", "0.1"), "stopped before its first epoch", "changed: lr")
    result = succeeds(bevmod(*work.resume(out)), "--resume")
    check(result.stdout.startswith(f"completed: {out} after 1/1 epochs"), f"--resume said {result.stdout[:100]!r}")


@case("train", "kill -9 after epoch 1 of 2: the same command is refused in one line; --resume completes")
def _(work: Work) -> None:
    out = work.folder() / "run"
    first = start(*work.train(out, 2))
    wait_until(lambda: (out / "state.pt").exists(), first, "epoch 1 was saved")
    kill(first)
    one_line(bevmod(*work.train(out, 2)), "already holds a run", "--resume")
    result = succeeds(bevmod(*work.resume(out)), "--resume")
    check(result.stdout.startswith(f"completed: {out} after 2/2 epochs"), f"--resume said {result.stdout[:100]!r}")


@case("train", "kill -9 while a checkpoint or state is being saved: the files there load, and the run finishes")
def _(work: Work) -> None:
    for _attempt in range(3):  # the kill must land while a temporary file exists: it may miss a short save
        out = work.folder() / "run"
        first = start(*work.train(out, 2))
        wait_until(lambda out=out: any(out.glob(".*.pt.*.partial")), first, "a save began", timeout=900)
        kill(first)
        if not any(out.glob(".*.partial")):
            continue
        for name in ("state.pt", "last.pt", "best.pt"):  # whatever is there is whole
            if (out / name).exists():
                succeeds(bevmod("info", out / name), f"info of the {name} left")
        finish = work.resume(out) if (out / "state.pt").exists() else work.train(out, 2)
        result = succeeds(bevmod(*finish), "the run's finish")
        check(result.stdout.startswith(f"completed: {out} after 2/2 epochs"), f"it said {result.stdout[:100]!r}")
        check(not any(out.glob(".*.partial")), "the temporary files are still there")
        return
    raise BrokenPromiseError("three kills all missed the saves")


@case(
    "train",
    "a full disk (1 MB) at the first checkpoint: one line with the space needed; after more space the same command completes",
)
def _(work: Work) -> None:
    with small_disk(1 << 20) as disk:
        out = disk / "run"
        one_line(bevmod(*work.train(out)), f"{out / 'last.pt'}", "no space left on the device", "it needs about")
        left = [name for name in ("last.pt", "best.pt", "state.pt") if (out / name).exists()]
        check(not left and not any(out.glob(".*.partial")), f"left {left} or temporary files")
        grow(disk, "256m")
        succeeds(bevmod(*work.train(out)), "the rerun with more space")


@case("train", "--pretrained of random bytes, and of a pickle that runs a command: one line each; nothing runs")
def _(work: Work) -> None:
    folder = work.folder()
    garbage = folder / "garbage.pth"
    garbage.write_bytes(os.urandom(4096))
    one_line(bevmod(*work.train(folder / "a"), "--pretrained", garbage), "garbage.pth")
    marker = folder / "it-ran"
    one_line(
        bevmod(*work.train(folder / "b"), "--pretrained", malicious_checkpoint(folder / "trap.pth", marker)), "trap.pth"
    )
    check(not marker.exists(), "the pickle's command ran")


@case("train", "--resume of a damaged state.pt or run.json: one line each")
def _(work: Work) -> None:
    run = work.folder() / "run"
    shutil.copytree(work.root / "run", run, ignore=shutil.ignore_patterns(".*"))
    truncated_copy(work.root / "run" / "state.pt", run / "state.pt")
    one_line(bevmod(*work.resume(run)), "state.pt", "not a readable training state")
    (run / "run.json").write_text("{ not json")
    one_line(bevmod(*work.resume(run)), "run.json")


second_writer("train", train_args, "run")
misplaced_output("train", train_args, "run")


# --- eval --------------------------------------------------------------------------------------------------


def eval_args(work: Work, out: Path) -> list[object]:
    return work.eval(out)


@case("eval", "a truncated checkpoint, a checkpoint pickle that runs a command: one line each; nothing runs")
def _(work: Work) -> None:
    folder = work.folder()
    one_line(bevmod(*work.eval(folder / "r", truncated_copy(work.checkpoint, folder / "best.pt"))), "best.pt")
    marker = folder / "it-ran"
    one_line(bevmod(*work.eval(folder / "r", malicious_checkpoint(folder / "trap.pt", marker))), "trap.pt")
    check(not marker.exists(), "the pickle's command ran")


@case("eval", "a labels MCAP or a checkpoint with one byte changed: one line naming the damage; no report written")
def _(work: Work) -> None:
    from mcap.reader import make_reader

    folder = work.folder()
    with open(work.labels, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[-1]  # the last drive's frames: the validation drive
    labels = bytearray(work.labels.read_bytes())
    labels[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    damaged = folder / "labels.mcap"
    damaged.write_bytes(labels)
    one_line(bevmod(*work.eval(folder / "r", labels=damaged)), "labels.mcap", "damaged", "chunk", "bevmod label")
    checkpoint = bytearray(work.checkpoint.read_bytes())
    checkpoint[len(checkpoint) // 2] ^= 0xFF  # inside the weights
    (folder / "best.pt").write_bytes(checkpoint)
    one_line(bevmod(*work.eval(folder / "r2", folder / "best.pt")), "best.pt", "damaged")
    check(not (folder / "r" / "report.json").exists() and not (folder / "r2" / "report.json").exists(), "a report")


@case("eval", "labels the flow cache was not made from, --threshold 2: one line each")
def _(work: Work) -> None:
    folder = work.folder()
    one_line(bevmod(*work.eval(folder / "r", labels=work.other_labels)))
    one_line(bevmod(*work.eval(folder / "r"), "--threshold", 2))


@case("eval", "kill -9 while scoring: no report.json left; the same command writes the report")
def _(work: Work) -> None:
    out = work.folder() / "report"
    first = start(*work.eval(out))
    wait_until(lambda: lock_holders(out), first, "it held its lock")
    kill(first)
    check(not (out / "report.json").exists(), "a report.json was left")
    succeeds(bevmod(*work.eval(out)), "the rerun")
    check((out / "report.json").is_file() and (out / "predictions.mcap").is_file(), "the rerun wrote no report")


file_in_the_way("eval", eval_args, "is an existing file")
second_writer("eval", eval_args, "report")
misplaced_output("eval", eval_args, "report")
full_disk("eval", eval_args, "report", 64 << 10, ("report.json", "report.md", "predictions.mcap"), needed=False)


# --- predict -----------------------------------------------------------------------------------------------


def predict_args(work: Work, out: Path) -> list[object]:
    return work.predict(out)


@case("predict", "a source that does not exist, a truncated checkpoint, --threshold 1.5: one line each")
def _(work: Work) -> None:
    folder = work.folder()
    one_line(bevmod(*work.predict(folder / "p", source=folder / "nowhere")), "nowhere")
    one_line(
        bevmod(*work.predict(folder / "p", checkpoint=truncated_copy(work.checkpoint, folder / "best.pt"))), "best.pt"
    )
    one_line(bevmod(*work.predict(folder / "p"), "--threshold", 1.5))


@case("predict", "a KITTI drive with a zero-byte frame: one line naming the PNG; no outputs")
def _(work: Work) -> None:
    root = kitti_copy(work)
    (root / DRIVE / "image_02" / "data" / "0000000004.png").write_bytes(b"")
    out = root.parent / "p"
    one_line(bevmod(*work.predict(out, source=root / DRIVE)), "0000000004.png")
    check(not (out / "predictions.mcap").exists() and not (out / "objects.jsonl").exists(), "outputs were left")


@case("predict", "kill -9 while predicting: neither file left; the same command writes both")
def _(work: Work) -> None:
    out = work.folder() / "pred"
    first = start(*work.predict(out))
    wait_until(lambda: lock_holders(out), first, "it held its lock")
    kill(first)
    left = [name for name in ("predictions.mcap", "objects.jsonl") if (out / name).exists()]
    check(not left, f"left {left}")
    succeeds(bevmod(*work.predict(out)), "the rerun")
    check((out / "predictions.mcap").is_file() and (out / "objects.jsonl").is_file(), "the rerun wrote no outputs")


file_in_the_way("predict", predict_args, "is an existing file")
second_writer("predict", predict_args, "pred")
misplaced_output("predict", predict_args, "pred")
full_disk("predict", predict_args, "pred", 64 << 10, ("predictions.mcap", "objects.jsonl"))


# --- info --------------------------------------------------------------------------------------------------


@case(
    "info", "a path that does not exist, random bytes named .pt, a checkpoint pickle that runs a command: one line each"
)
def _(work: Work) -> None:
    folder = work.folder()
    one_line(bevmod("info", folder / "nowhere.mcap"), "does not exist")
    garbage = folder / "garbage.pt"
    garbage.write_bytes(os.urandom(4096))
    one_line(bevmod("info", garbage), "garbage.pt")
    marker = folder / "it-ran"
    one_line(bevmod("info", malicious_checkpoint(folder / "trap.pt", marker)), "trap.pt")
    check(not marker.exists(), "the pickle's command ran")
