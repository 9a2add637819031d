"""A disk that fills while the parts are written, or during the merge: one line naming the output and the space
needed, nothing a later stage takes as complete, and a rerun with space that finishes the job."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from functools import partial
from pathlib import Path

import pytest
from flow_frames import SlidingTexture
from test_stage import DRIVE_A, DRIVE_B, assert_same_cache, run

from bevmod_core.errors import InputError
from bevmod_core.provenance import sha256_file
from bevmod_core.testing import small_filesystem

# 2 drives x 30 pairs at 256x192: 196,608 bytes per field, 11.8 MB of parts, then as much again for the cache.
SOURCE = partial(SlidingTexture, drives={DRIVE_A: 31, DRIVE_B: 31}, size=(256, 192))
MB = 1_000_000


def _ballast(root: Path, leave_free: int) -> Path:
    """A file that fills the disk up to ``leave_free`` bytes."""
    ballast = root / "ballast"
    with open(ballast, "wb") as f:
        f.truncate(0)
        f.write(b"\0" * max(0, os.statvfs(root).f_bavail * os.statvfs(root).f_frsize - leave_free))
    return ballast


def _assert_nothing_taken_as_complete(out: Path) -> None:
    parts = out.with_name(out.name + ".parts")
    assert not out.exists()
    for path in parts.iterdir() if parts.exists() else []:
        assert not path.name.endswith(".partial"), path
        if path.suffix == ".h5":  # every part left is complete: its bytes match the record made when it was written
            assert (parts / (path.name + ".sha256")).read_text().split()[0] == sha256_file(path)


def _assert_one_line_naming(error: InputError, out: Path) -> None:
    text = error.one_line()
    assert "\n" not in text and text.startswith(f"{out}: cannot write the output: no space left on the device")
    assert "it needs about" in text and "MB free" in text


@pytest.mark.parametrize("workers", [1, 2])
def test_a_disk_full_while_writing_parts(tmp_path, workers):
    with small_filesystem(32 * MB) as root:
        out = root / "flow.h5"
        ballast = _ballast(root, leave_free=3 * MB)
        with pytest.raises(InputError) as caught:
            run(out, source=SOURCE, workers=workers, segment_frames=4)
        _assert_one_line_naming(caught.value, out)
        _assert_nothing_taken_as_complete(out)
        ballast.unlink()
        summary = run(out, source=SOURCE, workers=workers, segment_frames=4)
        assert summary.reused > 0 and summary.computed + summary.reused == 60
        run(tmp_path / "reference.h5", source=SOURCE)
        assert_same_cache(out, tmp_path / "reference.h5")


def test_a_disk_full_during_the_merge_keeps_the_parts_for_the_rerun(tmp_path):
    with small_filesystem(48 * MB) as root:
        out = root / "flow.h5"
        ballast = _ballast(root, leave_free=16 * MB)  # the parts fit, the merged cache beside them does not
        with pytest.raises(InputError) as caught:
            run(out, source=SOURCE, segment_frames=8)
        _assert_one_line_naming(caught.value, out)
        _assert_nothing_taken_as_complete(out)
        assert len(list(out.with_name("flow.h5.parts").glob("part-*.h5"))) == 8  # all of them
        ballast.unlink()
        summary = run(out, source=SOURCE, segment_frames=8)
        assert (summary.computed, summary.reused) == (0, 60)
        run(tmp_path / "reference.h5", source=SOURCE)
        assert_same_cache(out, tmp_path / "reference.h5")


def test_a_full_disk_ends_the_process_cleanly():
    """No traceback from HDF5 at exit, no crash: the process prints its one line and exits 1."""
    with small_filesystem(2 * MB) as root:
        script = textwrap.dedent(f"""
            import sys
            sys.path.insert(0, {str(Path(__file__).parent)!r})
            from functools import partial
            from flow_frames import SlidingTexture
            from bevmod_core.errors import BevmodError
            from bevmod_flow import flow_cache_from
            if __name__ == "__main__":
                try:
                    flow_cache_from(partial(SlidingTexture, drives={{"d": 31}}, size=(256, 192)), {str(root / "flow.h5")!r},
                                    source_name="synthetic.mcap", workers=2)
                except BevmodError as exc:
                    print(exc.one_line(), file=sys.stderr)
                    sys.exit(1)
        """)
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
        assert result.returncode == 1, result.stderr
        assert result.stderr.strip().splitlines() == [result.stderr.strip()], result.stderr
        assert "no space left on the device" in result.stderr
