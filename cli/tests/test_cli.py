"""The `bevmod` command itself: the command table, `info`, and the one-line user error."""

from __future__ import annotations

import json
import shutil

import pytest

from bevmod_cli.testing import bevmod, bevmod_ok


def test_help_lists_the_commands():
    result = bevmod("--help")
    assert result.returncode == 0
    for command in ("info", "synth"):
        assert command in result.stdout


def test_version_is_the_commands_own():
    from importlib.metadata import version

    result = bevmod("--version")
    assert result.returncode == 0 and result.stdout.splitlines()[0] == f"bevmod {version('bevmod')}"


def test_info_of_the_real_sample(kitti_sample):
    result = bevmod_ok("info", str(kitti_sample), "--json")
    drive = json.loads(result.stdout)["drives"]["2011_09_26_drive_0001_sync"]
    assert drive["frames"] == 108 and drive["image_02_frames"] == 6 and drive["image_02_size"] == "497x150"
    assert drive["tracklets"] == {"Car": 12, "Cyclist": 2, "Tram": 1}


def test_user_error_is_one_line_and_exit_1(tmp_path):
    result = bevmod("info", str(tmp_path / "nowhere"))
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [f"error: {tmp_path / 'nowhere'}: does not exist"]
    assert "Traceback" not in result.stderr


def test_malformed_kitti_is_one_line(kitti_sample, tmp_path):
    date = tmp_path / "2011_09_26"
    shutil.copytree(kitti_sample / "2011_09_26", date, ignore=shutil.ignore_patterns("image_0[013]"))
    xml = date / "2011_09_26_drive_0001_sync" / "tracklet_labels.xml"
    xml.write_text(xml.read_text()[:5000])
    result = bevmod("info", str(tmp_path))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "tracklet XML is malformed" in lines[0] and str(xml) in lines[0]


@pytest.mark.parametrize("args", [["info"], ["no-such-command"]])
def test_usage_errors_exit_2(args):
    assert bevmod(*args).returncode == 2


def test_flip_average_means_the_same_in_eval_and_predict():
    from bevmod_cli.options import flip_average_override
    from bevmod_core.errors import ConfigError

    assert [flip_average_override(v) for v in ("auto", "on", "off")] == [None, True, False]
    with pytest.raises(ConfigError, match="--flip-average 'always' is not one of auto, on, off"):
        flip_average_override("always")
