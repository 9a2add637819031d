"""The flow cache layout: writer, completion record, raw chunk copy and the reader's refusals."""

from __future__ import annotations

import errno
import pickle
import zlib

import h5py
import numpy as np
import pytest

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.flowcache import (
    INDEX_CHECKSUM,
    LAYOUT,
    FlowCacheReader,
    FlowCacheWriter,
    all_finite,
    flow_provenance,
    index_checksum,
    to_float16,
    to_float32,
)
from bevmod_core.testing import small_filesystem

DRIVE = "2011_09_26_drive_0001_sync"


def _provenance(**params):
    return flow_provenance("dis", {"preset": "tuned", **params}, 0.5, "labels-1234")


def _field(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, 20, (6, 8, 2)).astype(np.float32)


def test_round_trip_and_attributes(tmp_path):
    provenance = _provenance()
    with FlowCacheWriter(tmp_path / "c.h5", provenance) as writer:
        writer.add_drive(DRIVE, [1, 2, 5], field_size=(8, 6), image_size=(16, 12))
        for frame in (1, 2, 5):
            writer.write(DRIVE, frame, _field(frame))
        writer.commit()
    with FlowCacheReader(tmp_path / "c.h5") as cache:
        assert cache.frames() == [(DRIVE, 1), (DRIVE, 2), (DRIVE, 5)] and cache.drives() == [DRIVE]
        assert cache.artifact_id == provenance["artifact_id"] and cache.labels_artifact_id == "labels-1234"
        assert cache.scale == 0.5 and cache.config["params"] == {"preset": "tuned"}
        assert cache.field_size(DRIVE) == (8, 6) and cache.image_size(DRIVE) == (16, 12)
        flow = cache.flow(DRIVE, 2)
        assert flow.dtype == np.float32
        np.testing.assert_array_equal(flow, _field(2).astype(np.float16).astype(np.float32))
    with h5py.File(tmp_path / "c.h5") as f:
        assert f.attrs["layout"] == LAYOUT and "bevmod_version" in f.attrs and "provenance" in f.attrs
        assert f[DRIVE]["flow"].chunks == (1, 6, 8, 2)


def test_artifact_id_follows_the_settings_and_the_labels():
    assert _provenance()["artifact_id"] == _provenance()["artifact_id"]
    assert _provenance(patch_stride=3)["artifact_id"] != _provenance()["artifact_id"]
    assert flow_provenance("dis", {"preset": "tuned"}, 0.5, "labels-9")["artifact_id"] != _provenance()["artifact_id"]


def test_rows_are_done_only_after_commit(tmp_path):
    writer = FlowCacheWriter(tmp_path / "c.h5", _provenance())
    writer.add_drive(DRIVE, [1, 2], field_size=(8, 6), image_size=(8, 6))
    writer.write(DRIVE, 1, _field(1))
    writer.commit()
    writer.write(DRIVE, 2, _field(2))  # written but never committed
    writer.close()
    with FlowCacheReader(tmp_path / "c.h5") as cache:
        assert cache.has(DRIVE, 1) and not cache.has(DRIVE, 2)
        with pytest.raises(InputError, match=r"no flow for drive .* frame 2"):
            cache.flow(DRIVE, 2)


def test_copy_moves_stored_chunks_unchanged(tmp_path):
    with FlowCacheWriter(tmp_path / "a.h5", _provenance()) as writer:
        writer.add_drive(DRIVE, [3], field_size=(8, 6), image_size=(8, 6))
        writer.write(DRIVE, 3, _field(3))
        writer.commit()
    with FlowCacheReader(tmp_path / "a.h5") as part, FlowCacheWriter(tmp_path / "b.h5", _provenance()) as writer:
        writer.add_drive(DRIVE, [3, 4], field_size=(8, 6), image_size=(8, 6))
        writer.copy(DRIVE, 3, part)
        writer.commit()
        stored = part.raw_chunk(DRIVE, 3)
    with FlowCacheReader(tmp_path / "b.h5") as merged:
        assert merged.frames() == [(DRIVE, 3)]
        assert merged.raw_chunk(DRIVE, 3) == stored
        np.testing.assert_array_equal(merged.flow(DRIVE, 3), _field(3).astype(np.float16).astype(np.float32))


def test_reader_pickles_by_reopening(tmp_path):
    with FlowCacheWriter(tmp_path / "c.h5", _provenance()) as writer:
        writer.add_drive(DRIVE, [1], field_size=(8, 6), image_size=(8, 6))
        writer.write(DRIVE, 1, _field(1))
        writer.commit()
    with FlowCacheReader(tmp_path / "c.h5") as cache:
        clone = pickle.loads(pickle.dumps(cache))
        np.testing.assert_array_equal(clone.flow(DRIVE, 1), cache.flow(DRIVE, 1))
        clone.close()


def test_what_is_not_a_flow_cache_is_refused_in_one_line(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        FlowCacheReader(tmp_path / "missing.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(InputError, match="not a readable HDF5 file"):
        FlowCacheReader(tmp_path / "text.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["layout"] = "something.else/1"
    with pytest.raises(InputError, match="not a bevmod flow cache"):
        FlowCacheReader(tmp_path / "other.h5")
    with FlowCacheWriter(tmp_path / "broken.h5", _provenance()) as writer:
        writer.add_drive(DRIVE, [1, 2], field_size=(8, 6), image_size=(8, 6))
    with h5py.File(tmp_path / "broken.h5", "a") as f:
        del f[DRIVE]["done"]
    with pytest.raises(InputError, match="not a complete bevmod flow cache"):
        FlowCacheReader(tmp_path / "broken.h5")
    for name in ("text.h5", "other.h5", "broken.h5"):
        with pytest.raises(InputError) as info:
            FlowCacheReader(tmp_path / name)
        assert "\n" not in str(info.value)


def _cache(path, frames=(1, 2, 3)):
    with FlowCacheWriter(path, _provenance()) as writer:
        writer.add_drive(DRIVE, list(frames), field_size=(8, 6), image_size=(8, 6))
        for frame in frames:
            writer.write(DRIVE, frame, _field(frame))
        writer.commit()
    return path


def test_every_field_carries_the_crc_of_its_stored_bytes(tmp_path):
    _cache(tmp_path / "c.h5")
    with h5py.File(tmp_path / "c.h5") as f:
        flow, crc = f[DRIVE]["flow"], f[DRIVE]["crc32"][:]
        assert [zlib.crc32(flow.id.read_direct_chunk((row, 0, 0, 0))[1]) for row in range(3)] == list(crc)
        assert crc.dtype == np.uint32 and len(set(crc)) == 3


def test_a_damaged_field_is_refused_naming_the_file_drive_and_frame(tmp_path):
    path = _cache(tmp_path / "c.h5")
    with h5py.File(path) as f:
        offset = f[DRIVE]["flow"].id.get_chunk_info(1).byte_offset  # the stored bytes of frame 2
    data = bytearray(path.read_bytes())
    data[offset + 5] ^= 0x40
    path.write_bytes(bytes(data))
    with FlowCacheReader(path) as cache:
        cache.flow(DRIVE, 1), cache.flow(DRIVE, 3)  # the others read as before
        with pytest.raises(InputError) as caught:
            cache.flow(DRIVE, 2)
    line = caught.value.one_line()
    assert line.startswith(f"{path}: damaged flow field of drive {DRIVE} frame 2: its bytes do not match the checksum")
    assert "--force" in line and "\n" not in line


def test_non_finite_values_are_refused_even_with_a_matching_crc(tmp_path):
    path = _cache(tmp_path / "c.h5")
    with h5py.File(path, "a") as f:
        field = f[DRIVE]["flow"][2]
        field[3, 4, 1] = np.nan
        f[DRIVE]["flow"][2] = field  # written through h5py: the CRC no longer matches
    with FlowCacheReader(path) as cache, pytest.raises(InputError, match="frame 3: its bytes do not match"):
        cache.flow(DRIVE, 3)
    # and with the CRC made to match (and the index checksum over the CRCs): the values themselves are refused
    for bad in (np.nan, np.inf, -np.inf):
        with h5py.File(path, "a") as f:
            field[3, 4, 1] = bad
            f[DRIVE]["flow"][2] = field
            f[DRIVE]["crc32"][2] = zlib.crc32(f[DRIVE]["flow"].id.read_direct_chunk((2, 0, 0, 0))[1])
            f.attrs[INDEX_CHECKSUM] = np.uint32(index_checksum(f))
        with FlowCacheReader(path) as cache, pytest.raises(InputError) as caught:
            cache.flow(DRIVE, 3)
        assert caught.value.one_line().startswith(f"{path}: damaged flow field of drive {DRIVE} frame 3: it holds NaN")


def test_the_writer_refuses_non_finite_fields(tmp_path):
    with FlowCacheWriter(tmp_path / "c.h5", _provenance()) as writer:
        writer.add_drive(DRIVE, [1], field_size=(8, 6), image_size=(8, 6))
        field = _field(1)
        field[0, 0, 0] = 1e6  # beyond float16: it would be stored as infinity
        with pytest.raises(ValueError, match=f"drive {DRIVE} frame 1: the flow field holds NaN or infinity"):
            writer.write(DRIVE, 1, field)


def test_a_cache_of_the_older_layout_is_refused_with_the_fix(tmp_path):
    path = _cache(tmp_path / "c.h5")
    with h5py.File(path, "a") as f:
        f.attrs["layout"] = "bevmod.flow_cache/1"
    with pytest.raises(StaleArtifactError) as caught:
        FlowCacheReader(path)
    assert "older layout (bevmod.flow_cache/1, without per-field checksums)" in str(caught.value)
    assert "bevmod flow LABELS_MCAP --out FILE --force" in str(caught.value)


def test_float16_conversions_are_numpys_bit_for_bit():
    rng = np.random.default_rng(0)
    values = rng.integers(0, 2**32, 2_000_000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    values = values[np.isfinite(values)][: 2 * 1000 * 600].reshape(600, 1000, 2)
    values[0, :4, 0] = [-0.0, 65504, 65520, 1e-8]  # sign of zero, largest half, overflow, underflow
    half = to_float16(values)
    assert half.dtype == np.float16 and half.shape == values.shape
    with np.errstate(over="ignore"):  # numpy warns of the overflow that the reference makes on purpose
        reference = values.astype(np.float16)
    np.testing.assert_array_equal(half.view(np.uint16), reference.view(np.uint16))
    every_half = np.arange(2**16, dtype=np.uint16).view(np.float16)
    finite = every_half[np.isfinite(every_half)].reshape(-1, 2)
    np.testing.assert_array_equal(to_float32(finite), finite.astype(np.float32))
    assert all_finite(finite) and not all_finite(np.array([1, np.nan], np.float16))
    assert not all_finite(np.array([np.inf, 1], np.float16))


def test_a_full_disk_is_the_os_error_with_the_file_closed_cleanly():
    with small_filesystem(64 * 1024) as root:
        writer = FlowCacheWriter(root / "c.h5", _provenance())
        with pytest.raises(OSError) as caught:  # the disk fills in one of the writes
            writer.add_drive(DRIVE, list(range(1, 41)), field_size=(64, 48), image_size=(64, 48))
            for frame in range(1, 41):
                writer.write(DRIVE, frame, np.ones((48, 64, 2), np.float32))
            writer.commit()
        assert caught.value.errno == errno.ENOSPC
        writer.close()  # the error was said once; the file closes without another
