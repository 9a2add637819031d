"""Safe outputs: write-then-rename, one writer, disk errors as one line, resumable parts verified before reuse."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bevmod_core.atomic import atomic_path, exclusive_lock, output_errors, place_problem, writable_folder
from bevmod_core.errors import InputError
from bevmod_core.parts import PartsFolder
from bevmod_core.testing import small_filesystem


def test_atomic_path_leaves_nothing_when_the_block_fails(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    with pytest.raises(ValueError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise ValueError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_refuses_a_folder_and_a_file_in_place_of_its_folder(tmp_path: Path) -> None:
    (tmp_path / "folder").mkdir()
    with pytest.raises(InputError, match="is a folder"), atomic_path(tmp_path / "folder"):
        pass
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="existing file"), atomic_path(tmp_path / "file" / "out.bin"):
        pass


def test_place_problem_reads_errno_and_c_library_text() -> None:
    assert place_problem(OSError(errno.ENOSPC, "No space left on device")) == "no space left on the device"
    h5py_like = OSError("Can't synchronously write data (file write failed: errno = 28, error message = 'x')")
    assert place_problem(h5py_like) == "no space left on the device"
    wrapped = RuntimeError("saving failed")
    wrapped.__cause__ = OSError(errno.EROFS, "Read-only file system")
    assert place_problem(wrapped) == "the file system is read-only"
    assert place_problem(OSError(errno.ENOENT, "No such file")) is None


def test_output_errors_keeps_other_errors_as_they_are(tmp_path: Path) -> None:
    with pytest.raises(OSError, match="No such file"), output_errors(tmp_path / "x"):
        raise OSError(errno.ENOENT, "No such file")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_one_line(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    with pytest.raises(InputError, match="not writable"):
        writable_folder(folder)


def test_a_full_disk_is_one_line_naming_the_output_and_the_space() -> None:
    with small_filesystem(256 * 1024) as root:
        target = root / "big.bin"
        with pytest.raises(InputError) as caught, atomic_path(target, needed_bytes=10**6) as tmp:
            tmp.write_bytes(b"\0" * 10**6)
        text = caught.value.one_line()
        assert str(target) in text and "no space left" in text and "1.0 MB" in text and "free" in text
        assert list(root.iterdir()) == []  # the partial file is gone


def test_a_second_writer_is_refused_while_the_first_holds_the_lock(tmp_path: Path) -> None:
    lock = tmp_path / "run" / "lock"
    with exclusive_lock(lock, "train", tmp_path / "run"):
        code = (
            "import sys; from pathlib import Path; from bevmod_core.atomic import exclusive_lock\n"
            "from bevmod_core.errors import InputError\n"
            f"try:\n    exclusive_lock(Path({str(lock)!r}), 'train', Path('run')).__enter__()\n"
            "except InputError as e:\n    print(e.one_line()); sys.exit(3)\n"
        )
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert result.returncode == 3 and "another `bevmod train` is writing this output" in result.stdout
    with exclusive_lock(lock, "train", tmp_path / "run"):  # released: a later run takes it
        pass


def test_parts_are_verified_before_reuse(tmp_path: Path) -> None:
    logged: list[str] = []
    out = tmp_path / "labels.mcap"
    with PartsFolder(out, "label", logged.append) as parts:
        for name in ("a.mcap", "b.mcap", "c.mcap"):
            with parts.write(name) as tmp:
                tmp.write_bytes(name.encode() * 100)
        (parts.folder / ".d.mcap.123.partial").write_bytes(b"killed mid-part")
    with PartsFolder(out, "label", logged.append) as parts:
        assert not list(parts.folder.glob("*.partial"))  # a killed run's leftovers are cleared
        damaged = parts.path("b.mcap")
        data = bytearray(damaged.read_bytes())
        data[10] ^= 0xFF
        damaged.write_bytes(bytes(data))
        parts.path("c.mcap.sha256").unlink()
        assert parts.verified("a.mcap") == parts.path("a.mcap")
        assert parts.verified("b.mcap") is None and not damaged.exists()
        assert parts.verified("c.mcap") is None
        assert parts.verified("never-written.mcap") is None
        assert parts.names() == ["a.mcap"]
        parts.remove()
    assert not (tmp_path / "labels.mcap.parts").exists()
    assert any("b.mcap" in line and "do not match" in line for line in logged)
    assert any("c.mcap" in line and "no checksum record" in line for line in logged)


def test_a_part_that_fails_is_not_recorded(tmp_path: Path) -> None:
    with PartsFolder(tmp_path / "out.h5", "flow") as parts:
        with pytest.raises(RuntimeError), parts.write("p.h5") as tmp:
            tmp.write_bytes(b"x")
            raise RuntimeError("worker died")
        assert parts.names() == [] and parts.verified("p.h5") is None
