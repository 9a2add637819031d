"""`--shard K/N`: a deterministic, balanced split; shards side by side on one parts folder; the merge makes exactly
the artifact of one unsharded run (same artifact_id, same bytes but for the creation time)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from bevmod_core.errors import ConfigError, InputError
from bevmod_core.shards import Shard
from bevmod_core.testing import normalised_mcap
from bevmod_label import label_kitti
from bevmod_label.shards import shard_drives


@dataclass
class FakeDrive:
    name: str
    frames: int | None  # None: its timestamps cannot be read

    @property
    def num_frames(self) -> int:
        if self.frames is None:
            raise InputError("timestamps.txt: not a timestamp", self.name)
        return self.frames


def normalised(path: Path) -> bytes:
    return normalised_mcap(path)


# The split rule itself is tested in packages/core/tests/test_shards.py.


def test_the_drives_split_by_their_frames_in_the_order_found():
    frames = [100, 4500, 300, 1200, 800, 2500, 150, 1200, 600]
    drives = [FakeDrive(f"2011_09_26_drive_{i:04d}_sync", n) for i, n in enumerate(frames, start=1)]
    shards = [shard_drives(Shard(k, 3), drives) for k in (1, 2, 3)]
    assert [sum(d.num_frames for d in s) for s in shards] == [4500, 3400, 3450]
    assert sorted(d.name for s in shards for d in s) == sorted(d.name for d in drives)  # each drive exactly once
    assert all(s == [d for d in drives if d in s] for s in shards)  # in the order given
    backwards = list(reversed(drives))
    assert [shard_drives(Shard(k, 3), backwards) for k in (1, 2, 3)] == [s[::-1] for s in shards]


def test_a_drive_whose_frames_cannot_be_counted_still_gets_a_shard_as_0_frames():
    drives = [FakeDrive("a", 10), FakeDrive("broken", None), FakeDrive("b", 4)]
    shards = [shard_drives(Shard(k, 2), drives) for k in (1, 2)]
    # a (10) -> 1; b (4) -> 2; broken (0) -> 2, the lighter: it is reported by the shard that labels it
    assert [[d.name for d in s] for s in shards] == [["a"], ["broken", "b"]]


@pytest.fixture
def four_drives(synth_copy) -> Path:
    return synth_copy(copies=2)


def test_shards_then_the_merge_make_the_artifact_of_one_run(four_drives, tmp_path):
    whole = label_kitti(four_drives, tmp_path / "whole.mcap", workers=2)
    out = tmp_path / "sharded.mcap"
    drives = set()
    for k in (1, 2, 3):
        summary = label_kitti(four_drives, out, shard=Shard(k, 3))
        assert summary.artifact_id is None and not out.exists()
        drives |= {d.drive for d in summary.drives}
    assert len(drives) == 4
    merged = label_kitti(four_drives, out, merge_only=True)
    assert sorted(merged.reused) == sorted(drives)  # nothing labelled again
    assert merged.artifact_id == whole.artifact_id
    assert normalised(out) == normalised(tmp_path / "whole.mcap")
    assert not out.with_name("sharded.mcap.parts").exists()


def test_merge_only_names_the_drives_a_shard_has_not_labelled(four_drives, tmp_path):
    out = tmp_path / "labels.mcap"
    label_kitti(four_drives, out, shard=Shard(1, 2))
    with pytest.raises(InputError, match=r"--merge: 2 drives have no finished part") as caught:
        label_kitti(four_drives, out, merge_only=True)
    assert "2011_09_26_drive_" in caught.value.one_line() and not out.exists()
    summary = label_kitti(four_drives, out)  # a plain run labels what is missing and merges
    assert len(summary.reused) == 2 and len(summary.drives) == 4


def test_a_shard_skips_its_invalid_drive_and_the_merge_reports_it(four_drives, tmp_path):
    bad = four_drives / "2011_09_26" / "2011_09_26_drive_0002_sync" / "image_02" / "data" / "0000000004.png"
    bad.write_bytes(bad.read_bytes()[:-100])  # found while labelling, not by the header check
    out = tmp_path / "labels.mcap"
    for k in (1, 2):
        label_kitti(four_drives, out, shard=Shard(k, 2), skip_invalid=True)
    merged = label_kitti(four_drives, out, skip_invalid=True, merge_only=True)
    whole = label_kitti(four_drives, tmp_path / "whole.mcap", skip_invalid=True)
    assert merged.skipped == whole.skipped and len(merged.skipped) == 1 and str(bad) in merged.skipped[0]
    assert normalised(out) == normalised(tmp_path / "whole.mcap")


def test_shard_and_merge_together_are_refused(four_drives, tmp_path):
    with pytest.raises(ConfigError, match="cannot be one shard"):
        label_kitti(four_drives, tmp_path / "x.mcap", shard=Shard(1, 2), merge_only=True)
