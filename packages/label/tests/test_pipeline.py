"""The run around the labels: bad drives, --skip-invalid, overrides, interruption, and the process pool."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from bevmod_core.errors import BevmodError, ConfigError
from bevmod_core.labels import LabelsReader
from bevmod_core.progress import NullProgress
from bevmod_label import label_kitti

DRIVE = "2011_09_26_drive_0001_sync"


def drive_dir(root: Path, number: str = "0001") -> Path:
    return root / "2011_09_26" / f"2011_09_26_drive_{number}_sync"


def no_tracklets(root: Path) -> None:
    (drive_dir(root) / "tracklet_labels.xml").unlink()


def image_beyond_oxts(root: Path) -> None:
    data = drive_dir(root) / "image_02" / "data"
    shutil.copy(data / "0000000000.png", data / "0000000200.png")


def more_image_stamps_than_oxts(root: Path) -> None:
    stamps = drive_dir(root) / "image_02" / "timestamps.txt"
    last = stamps.read_text().splitlines()[-1]
    stamps.write_text(stamps.read_text() + (last + "\n") * 110)


def tracklet_past_the_last_frame(root: Path) -> None:
    xml = drive_dir(root) / "tracklet_labels.xml"
    xml.write_text(xml.read_text().replace("<first_frame>0</first_frame>", "<first_frame>100</first_frame>", 1))


def calibration_missing(root: Path) -> None:
    (root / "2011_09_26" / "calib_velo_to_cam.txt").unlink()


BAD_INPUTS = {
    no_tracklets: "no tracklet_labels.xml: a drive without tracklets cannot be labelled",
    image_beyond_oxts: "image_02 holds frame 200 but oxts has 108 packets",
    more_image_stamps_than_oxts: "image_02 has 116 timestamps but oxts has 108 packets",
    tracklet_past_the_last_frame: "tracklet 0 (Car) reaches frame 113, but the drive has 108 frames",
    calibration_missing: "calibration file is missing",
}


@pytest.mark.parametrize("damage", BAD_INPUTS, ids=lambda f: f.__name__)
def test_each_bad_input_is_one_clear_line(damage, sample_copy, tmp_path):
    damage(sample_copy)
    with pytest.raises(BevmodError) as caught:
        label_kitti(sample_copy, tmp_path / "out.mcap")
    line = caught.value.one_line()
    print(line)
    assert "\n" not in line
    assert BAD_INPUTS[damage] in line
    assert str(sample_copy) in line  # names the file or folder
    assert "--skip-invalid" in line
    assert not (tmp_path / "out.mcap").exists()


def test_skip_invalid_labels_the_rest_and_reports_what_it_skipped(two_drives, tmp_path):
    root = two_drives
    (drive_dir(root, "0002") / "tracklet_labels.xml").unlink()
    summary = label_kitti(root, tmp_path / "out.mcap", skip_invalid=True)
    assert [d.drive for d in summary.drives] == [DRIVE]
    assert len(summary.skipped) == 1 and summary.skipped[0].startswith("2011_09_26_drive_0002_sync: ")
    with LabelsReader(tmp_path / "out.mcap") as labels:
        assert labels.drives == [DRIVE]
        assert labels.dataset["skipped"] == summary.skipped


def test_overrides_are_applied_and_recorded(sample_copy, tmp_path):
    overrides = tmp_path / "overrides.yaml"
    overrides.write_text(
        f"overrides:\n"
        f"  - {{drive: {DRIVE}, track_id: 4, frames: [10, 20], state: moving, note: checked by hand}}\n"
        f"  - {{drive: {DRIVE}, track_id: 3, state: static}}\n"
        f"  - {{drive: 2011_09_26_drive_0099_sync, track_id: 0, state: static}}\n"
    )
    summary = label_kitti(sample_copy, tmp_path / "out.mcap", overrides_path=overrides)
    assert summary.overrides_unused == [3]
    with LabelsReader(tmp_path / "out.mcap") as labels:
        for key in labels.frames:
            for obj in labels.record(key.drive, key.frame)["objects"]:
                if obj["track_id"] == 4:
                    assert obj["moving"] == (10 <= key.frame <= 20)
                    assert (obj["decided_by"] == "override") == (10 <= key.frame <= 20)
                if obj["track_id"] == 3:
                    assert not obj["moving"] and obj["decided_by"] == "override"
        recorded = labels.dataset["overrides"]
        assert [e["object_frames_set"] for e in recorded["entries"]] == [11, 108, 0]
        assert recorded["entries"][0]["note"] == "checked by hand"
        assert labels.dataset["provenance"]["inputs"]["overrides_sha256"] == recorded["sha256"]


def test_overrides_in_json_and_their_errors(sample_copy, tmp_path):
    good = tmp_path / "o.json"
    good.write_text(json.dumps([{"drive": DRIVE, "track_id": 0, "state": "moving"}]))
    label_kitti(sample_copy, tmp_path / "out.mcap", overrides_path=good)
    with LabelsReader(tmp_path / "out.mcap") as labels:
        assert labels.record(DRIVE, 0)["objects"][0]["moving"]
    for entry, message in [
        ({"drive": DRIVE, "track_id": 0, "state": "parked"}, "state must be 'moving' or 'static'"),
        ({"drive": DRIVE, "track_id": 15, "state": "static"}, "names track 15, but the drive has 15 tracks"),
        ({"drive": DRIVE, "track_id": 0, "frames": [50, 60], "state": "static"}, "miss the track's frames 0..13"),
        ({"drive": DRIVE, "track": 0, "state": "static"}, "unknown keys ['track']"),
    ]:
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({"overrides": [entry]}))
        with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(")) as caught:
            label_kitti(sample_copy, tmp_path / "never.mcap", overrides_path=bad)
        assert str(bad) in caught.value.one_line()
    assert not (tmp_path / "never.mcap").exists()


class InterruptAt(NullProgress):
    """Raises KeyboardInterrupt (what Ctrl-C raises) at the ``n``-th step of task ``key``."""

    def __init__(self, key: str, n: int):
        self.key, self.n, self.seen = key, n, 0

    def advance(self, key: str, steps: int = 1) -> None:
        if key == self.key:
            self.seen += steps
            if self.seen >= self.n:
                raise KeyboardInterrupt


class Logged(NullProgress):
    def __init__(self) -> None:
        self.lines: list[str] = []

    def log(self, message: str) -> None:
        self.lines.append(message)


@pytest.mark.parametrize(("key", "n", "parts_kept"), [(DRIVE, 1, 0), (DRIVE, 60, 0), ("merge", 1, 1)])
def test_an_interrupted_run_leaves_no_output_and_a_rerun_completes(sample_copy, tmp_path, key, n, parts_kept):
    """Interrupted while labelling: nothing is left. Interrupted while merging: only the finished part, reused."""
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    with pytest.raises(KeyboardInterrupt):
        label_kitti(sample_copy, out_dir / "labels.mcap", progress=InterruptAt(key, n))
    parts = out_dir / "labels.mcap.parts"
    assert [p.name for p in out_dir.iterdir()] == (["labels.mcap.parts"] if parts_kept else [])
    if parts_kept:  # the finished drive's part and its checksum record, no temporary file
        kept = sorted(p.name for p in parts.iterdir() if not p.name.startswith("lock"))
        assert len(kept) == 2 and kept[0].startswith(DRIVE) and kept[1] == kept[0] + ".sha256", kept
    log = Logged()
    summary = label_kitti(sample_copy, out_dir / "labels.mcap", progress=log)
    assert summary.reused == ([DRIVE] if parts_kept else [])
    assert [p.name for p in out_dir.iterdir()] == ["labels.mcap"]  # the parts folder is gone after the merge
    with LabelsReader(out_dir / "labels.mcap") as labels:
        assert len(labels.frames) == 108


class Recorder(NullProgress):
    def __init__(self) -> None:
        self.totals: dict[str, int | None] = {}
        self.done: dict[str, int] = {}

    def start(self, key: str, description: str, total: int | None) -> None:
        self.totals[key] = total
        self.done[key] = 0

    def advance(self, key: str, steps: int = 1) -> None:
        self.done[key] += steps


def test_the_process_pool_writes_what_one_process_writes(two_drives, tmp_path):
    root = two_drives
    serial = label_kitti(root, tmp_path / "serial.mcap", workers=1)
    progress = Recorder()
    pooled = label_kitti(root, tmp_path / "pooled.mcap", workers=2, progress=progress)
    assert progress.done == progress.totals  # every drive's bar (and the merge's) ran to its end
    assert pooled.artifact_id == serial.artifact_id
    with LabelsReader(tmp_path / "serial.mcap") as a, LabelsReader(tmp_path / "pooled.mcap") as b:
        assert a.frames == b.frames and len(a.frames) == 216
        assert all(a.record(k.drive, k.frame) == b.record(k.drive, k.frame) for k in a.frames)
        assert (a.image("2011_09_26_drive_0002_sync", 3) == b.image("2011_09_26_drive_0002_sync", 3)).all()


def test_interrupting_the_pool_leaves_nothing(two_drives, tmp_path):
    root = two_drives
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    with pytest.raises(KeyboardInterrupt):
        label_kitti(root, out_dir / "labels.mcap", workers=2, progress=InterruptAt(DRIVE, 5))
    assert not (out_dir / "labels.mcap").exists()
    left = [p.name for p in out_dir.rglob("*")]
    assert not [name for name in left if name.endswith(".partial")], left  # no half-written file anywhere
