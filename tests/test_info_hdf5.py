"""`bevmod info` on flow caches whose HDF5 metadata is damaged: a description or one line and exit 1, never a
traceback."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.flowcache import FlowCacheWriter, flow_provenance

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture
def cache(tmp_path):
    path = tmp_path / "flow.h5"
    with FlowCacheWriter(path, flow_provenance("dis", {"preset": "tuned"}, 1.0, "labels-1")) as writer:
        writer.add_drive(DRIVE, [1, 2], field_size=(8, 6), image_size=(8, 6))
        for frame in (1, 2):
            writer.write(DRIVE, frame, np.ones((6, 8, 2), np.float32))
        writer.commit()
    return path


def _assert_one_error_line(code: int, stderr: str, path) -> None:
    lines = stderr.strip().splitlines()
    assert code == 1 and len(lines) == 1 and lines[0].startswith(f"error: {path}: not a readable HDF5 file"), stderr


def test_a_truncated_cache_is_one_line(cache, bevmod_here):
    assert bevmod_here("info", str(cache))[0] == 0
    cache.write_bytes(cache.read_bytes()[: cache.stat().st_size // 2])
    _assert_one_error_line(*bevmod_here("info", str(cache))[::2], cache)


def test_garbage_over_an_attribute_is_one_line(cache, bevmod_here):
    data = bytearray(cache.read_bytes())
    at = data.find(b"bevmod.flow_cache/")  # the layout attribute's value, in the file's global heap
    data[at - 40 : at + 24] = np.random.default_rng(0).integers(0, 256, 64, dtype=np.uint8).tobytes()
    cache.write_bytes(bytes(data))
    _assert_one_error_line(*bevmod_here("info", str(cache))[::2], cache)


def test_garbage_anywhere_in_the_metadata_is_a_description_or_one_line(cache, bevmod_here):
    """16 garbage bytes at every 16th offset of the first 4 KiB (superblock, group headers, B-tree, heaps)."""
    original = cache.read_bytes()
    rng = np.random.default_rng(1)
    refused = 0
    for offset in range(0, min(4096, len(original)), 16):
        data = bytearray(original)
        data[offset : offset + 16] = rng.integers(0, 256, 16, dtype=np.uint8).tobytes()
        cache.write_bytes(bytes(data))
        code, _, stderr = bevmod_here("info", str(cache))  # anything but a clean exit would raise out of the test
        if code:
            _assert_one_error_line(code, stderr, cache)
            refused += 1
    assert refused > 0
