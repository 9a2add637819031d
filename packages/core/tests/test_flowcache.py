"""The flow cache layout: writer, completion record, raw chunk copy and the reader's refusals."""

from __future__ import annotations

import pickle

import h5py
import numpy as np
import pytest

from bevmod_core.errors import InputError
from bevmod_core.flowcache import LAYOUT, FlowCacheReader, FlowCacheWriter, flow_provenance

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
