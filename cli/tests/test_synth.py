"""`bevmod synth`: a small run through the command, what it prints, and bad options as one-line errors.

The library's checks of every option are in packages/synth/tests; here only that the command shows them.
"""

from __future__ import annotations

import pytest

from bevmod_cli.testing import bevmod, bevmod_ok


def test_synth_then_info(tmp_path):
    result = bevmod_ok("synth", str(tmp_path), "--drives", "2", "--frames", "3", "--size", "64x20", "--no-velodyne")
    assert f"wrote 2 drives under {tmp_path}" in result.stdout
    assert "2011_09_26_drive_0002_sync" in result.stdout  # the drive's line
    assert not result.stderr.strip()  # bars are drawn on a terminal only, and none is left behind
    info = bevmod("info", str(tmp_path), "--json")
    assert info.returncode == 0 and '"image_02_size": "64x20"' in info.stdout
    again = bevmod("synth", str(tmp_path), "--drives", "1", "--frames", "3", "--size", "64x20", "--no-velodyne")
    assert again.returncode == 1 and "already exists" in again.stderr and "--overwrite" in again.stderr


def test_a_rerun_keeps_the_drives_and_says_so(tmp_path):
    args = ["synth", str(tmp_path), "--drives", "2", "--frames", "2", "--size", "32x16", "--no-velodyne"]
    first = bevmod_ok(*args, "--workers", "2")
    assert "(2 worker processes)" in first.stdout
    again = bevmod_ok(*args)
    assert f"wrote 0 drives under {tmp_path}, kept 2 written before" in again.stdout
    assert again.stdout.count("kept (written before with these options)") == 2


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--size", "big"], "is not WIDTHxHEIGHT"),
        (["--frames", "1"], "frames must be"),
        (["--workers", "-1"], "workers must be >= 0"),
    ],
)
def test_bad_options_are_one_line(tmp_path, args, words):
    result = bevmod("synth", str(tmp_path / "out"), *args)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0]
    assert not (tmp_path / "out").exists()
