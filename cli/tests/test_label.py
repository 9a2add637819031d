"""`bevmod label`: the real sample end to end through the command, and a bad drive's one-line error."""

from __future__ import annotations

import json
import shutil

from bevmod_cli.testing import bevmod, bevmod_ok


def test_label_the_real_sample(kitti_sample, tmp_path):
    out = tmp_path / "x.mcap"
    result = bevmod_ok("label", str(kitti_sample), "--out", str(out), "--workers", "1")
    assert f"wrote {out}: 1 drives, 108 frames (6 with images)" in result.stdout
    assert "Cyclist" in result.stdout and "Moving" in result.stdout  # the statistics table
    assert "2011_09_26_drive_0001_sync" in result.stdout  # the drive's line
    assert not result.stderr.strip()  # bars are drawn on a terminal only, and none is left behind
    info = bevmod("info", str(out))
    assert info.returncode == 0 and "bevmod.dataset" in info.stdout


def test_a_drive_without_tracklets_is_one_line_and_exit_1(kitti_sample, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(kitti_sample, root)
    (root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "tracklet_labels.xml").unlink()
    result = bevmod("label", str(root), "--out", str(tmp_path / "x.mcap"))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "no tracklet_labels.xml" in lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_info_counts_every_drive_of_a_labels_mcap(kitti_sample, tmp_path):
    """A topic has one channel per drive; `info` adds them up."""
    root = tmp_path / "kitti"
    shutil.copytree(kitti_sample, root)
    date = root / "2011_09_26"
    shutil.copytree(date / "2011_09_26_drive_0001_sync", date / "2011_09_26_drive_0002_sync")
    out = tmp_path / "two.mcap"
    assert bevmod("label", str(root), "--out", str(out), "--workers", "1").returncode == 0
    info = bevmod_ok("info", str(out), "--json")
    tf = json.loads(info.stdout)["channels"]["/tf"]
    assert (tf["messages"], tf["channels"]) == (216, 2)
