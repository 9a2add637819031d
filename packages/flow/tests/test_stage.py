"""The flow stage on frames these tests make: the cache, reruns, refusals, kill -9 and damaged working files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from functools import partial
from pathlib import Path

import h5py
import numpy as np
import pytest
from flow_frames import SlidingTexture

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.provenance import sha256_file
from bevmod_flow import FlowConfig, compute_flow, flow_cache_from
from bevmod_flow.plan import flow_frames, plan_segments

DRIVE_A, DRIVE_B = "2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"


def run(out: Path, source=None, config=None, **kwargs):
    kwargs.setdefault("workers", 1)
    kwargs.setdefault("segment_frames", 3)
    return flow_cache_from(source or partial(SlidingTexture), out, config, source_name="synthetic.mcap", **kwargs)


def fields(path: Path) -> dict[tuple[str, int], np.ndarray]:
    with FlowCacheReader(path) as cache:
        return {key: cache.flow(*key) for key in cache.frames()}


def assert_same_cache(a: Path, b: Path) -> None:
    fa, fb = fields(a), fields(b)
    assert fa.keys() == fb.keys()
    for key in fa:
        np.testing.assert_array_equal(fa[key], fb[key], err_msg=str(key))
    with FlowCacheReader(a) as ca, FlowCacheReader(b) as cb:
        assert (ca.artifact_id, ca.config, ca.scale) == (cb.artifact_id, cb.config, cb.scale)


def test_pairs_are_consecutive_frames_with_images_and_segments_never_span_a_gap():
    source = SlidingTexture(drives={DRIVE_A: 8, DRIVE_B: 1}, missing=frozenset({(DRIVE_A, 4)}))
    todo = flow_frames(source.frames)
    assert todo == {DRIVE_A: [1, 2, 3, 6, 7]}  # no flow for 4 (no image) nor 5 (its predecessor has none)
    segments = plan_segments(todo, [DRIVE_A], size=2)
    assert [s.frames for s in segments] == [(1, 2), (3,), (6, 7)]


def test_cache_round_trip(tmp_path):
    out = tmp_path / "flow.h5"
    summary = run(out)
    assert (summary.frames, summary.computed, summary.reused, summary.drives) == (10, 10, 0, 2)
    assert not (tmp_path / "flow.h5.parts").exists()
    source = SlidingTexture()
    with FlowCacheReader(out) as cache:
        assert cache.frames() == [(DRIVE_A, f) for f in range(1, 7)] + [(DRIVE_B, f) for f in range(1, 5)]
        assert not cache.has(DRIVE_A, 0)
        assert cache.labels_artifact_id == "labels-aaaa" and cache.scale == 1.0
        assert cache.config["backend"] == "dis" and cache.config["params"]["preset"] == "tuned"
        assert cache.field_size(DRIVE_A) == cache.image_size(DRIVE_A) == (64, 48)
        flow = cache.flow(DRIVE_A, 3)
        assert flow.dtype == np.float32 and flow.shape == (48, 64, 2)
        # The stored field is the float16 of the flow of frame 2 -> 3.
        expected = compute_flow(source.image(DRIVE_A, 2), source.image(DRIVE_A, 3)).astype(np.float16)
        np.testing.assert_array_equal(flow, expected.astype(np.float32))
        with pytest.raises(InputError, match=r"no flow for drive .* frame 0"):
            cache.flow(DRIVE_A, 0)
    with h5py.File(out) as f:
        assert f.attrs["backend"] == "dis" and f.attrs["labels_artifact_id"] == "labels-aaaa"
        assert f[DRIVE_A]["flow"].dtype == np.float16 and f[DRIVE_A]["flow"].chunks == (1, 48, 64, 2)
        assert f[DRIVE_A]["done"][:].all() and list(f[DRIVE_A]["frame"][:]) == [1, 2, 3, 4, 5, 6]


def test_scale_is_recorded_and_sizes_the_fields(tmp_path):
    run(tmp_path / "flow.h5", config=FlowConfig(scale=0.5))
    with FlowCacheReader(tmp_path / "flow.h5") as cache:
        assert cache.scale == 0.5 and cache.field_size(DRIVE_B) == (32, 24) and cache.image_size(DRIVE_B) == (64, 48)


def test_worker_processes_give_the_same_cache(tmp_path):
    run(tmp_path / "one.h5")
    summary = run(tmp_path / "pool.h5", workers=2, segment_frames=2)
    assert summary.workers == 2
    assert_same_cache(tmp_path / "one.h5", tmp_path / "pool.h5")


def test_rerun_does_nothing(tmp_path):
    out = tmp_path / "flow.h5"
    run(out)
    before = out.stat().st_mtime_ns
    summary = run(out)
    assert (summary.computed, summary.reused) == (0, 10)
    assert out.stat().st_mtime_ns == before and not (tmp_path / "flow.h5.parts").exists()


def test_changed_params_or_another_source_are_refused_unless_forced(tmp_path):
    out = tmp_path / "flow.h5"
    run(out)
    changes = "gradient_descent_iterations 40 -> 25, preset tuned -> medium"
    with pytest.raises(StaleArtifactError, match=rf"other settings \({changes}\).*--force"):
        run(out, config=FlowConfig(preset="medium"))
    with pytest.raises(StaleArtifactError, match=r"scale 1.0 -> 0.5"):
        run(out, config=FlowConfig(scale=0.5))
    with pytest.raises(StaleArtifactError, match=r"other labels .*labels-aaaa.* labels-bbbb"):
        run(out, source=partial(SlidingTexture, artifact_id="labels-bbbb"))
    assert not (tmp_path / "flow.h5.parts").exists()  # a refusal leaves nothing behind
    summary = run(out, config=FlowConfig(preset="medium"), force=True)
    assert summary.computed == 10
    with FlowCacheReader(out) as cache:
        assert cache.config["params"]["preset"] == "medium"


def test_partial_work_of_other_settings_is_refused_unless_forced(tmp_path):
    out = tmp_path / "flow.h5"
    parts = _partial_run(tmp_path, out, stop_after_parts=2)
    with pytest.raises(StaleArtifactError, match="partial work with other settings"):
        run(out, config=FlowConfig(preset="fast"))
    assert list(parts.glob("part-*.h5"))
    run(out, config=FlowConfig(preset="fast"), force=True)
    run(tmp_path / "reference.h5", config=FlowConfig(preset="fast"))
    assert_same_cache(out, tmp_path / "reference.h5")


def test_bad_inputs_are_one_clear_line(tmp_path):
    no_images = partial(
        SlidingTexture, missing=frozenset((d, f) for d, n in SlidingTexture().drives.items() for f in range(n))
    )
    with pytest.raises(InputError, match=r"synthetic.mcap: .*has no camera frames"):
        run(tmp_path / "flow.h5", source=no_images)
    single = partial(SlidingTexture, drives={DRIVE_A: 1})
    with pytest.raises(InputError, match="no frame has its predecessor"):
        run(tmp_path / "flow.h5", source=single)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(InputError, match="is an existing file, not a folder"):
        run(blocker / "flow.h5")
    with pytest.raises(InputError, match="is a folder"):
        run(tmp_path)
    other = tmp_path / "other.h5"
    other.write_bytes(b"not hdf5")
    with pytest.raises(InputError, match="exists and is not a bevmod flow cache"):
        run(other)
    for exc in (InputError, StaleArtifactError):
        assert "\n" not in str(exc("x", tmp_path, hint="y"))


def _partial_run(tmp_path: Path, out: Path, stop_after_parts: int) -> Path:
    """Kill -9 a run in another process once ``stop_after_parts`` parts are on disk; return the parts folder."""
    parts = out.with_name(out.name + ".parts")
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from functools import partial
        from flow_frames import SlidingTexture
        from bevmod_flow import FlowConfig, flow_cache_from
        flow_cache_from(partial(SlidingTexture, **{KILL_SOURCE!r}), {str(out)!r}, FlowConfig(),
                        source_name="synthetic.mcap", workers=2, segment_frames=2)
    """)
    process = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 60
    try:
        while len(list(parts.glob("part-*.h5"))) < stop_after_parts:
            assert process.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no parts appeared"
            time.sleep(0.005)
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
    assert not out.exists()
    return parts


# Big enough that a run takes a few seconds: 2 drives x 30 frames at 256x192.
KILL_SOURCE = {"drives": {DRIVE_A: 31, DRIVE_B: 31}, "size": (256, 192)}


@pytest.mark.parametrize("stop_after_parts", [1, 12])
def test_kill_9_then_rerun_equals_an_uninterrupted_run(tmp_path, stop_after_parts):
    out = tmp_path / "flow.h5"
    source = partial(SlidingTexture, **KILL_SOURCE)
    _partial_run(tmp_path, out, stop_after_parts)
    summary = run(out, source=source, workers=2, segment_frames=2)
    assert summary.reused >= stop_after_parts * 2 and summary.computed + summary.reused == 60
    run(tmp_path / "reference.h5", source=source, workers=1, segment_frames=7)
    assert_same_cache(out, tmp_path / "reference.h5")


class Log:
    """A progress that keeps what the stage logs."""

    def __init__(self):
        self.messages: list[str] = []

    def start(self, key, description, total):
        pass

    def advance(self, key, steps=1):
        pass

    def log(self, message):
        self.messages.append(message)


def test_damaged_working_files_are_discarded_with_a_line_and_recomputed(tmp_path):
    out = tmp_path / "flow.h5"
    source = partial(SlidingTexture, **KILL_SOURCE)
    parts = _partial_run(tmp_path, out, stop_after_parts=5)
    kept = sorted(parts.glob("part-*.h5"))
    flipped, truncated, unreadable = kept[0], kept[1], kept[2]
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte of a field: the file still opens, its checksum does not match
    flipped.write_bytes(bytes(data))
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    # Garbage whose checksum record matches: verified, then unreadable as a cache file.
    unreadable.write_bytes(os.urandom(4096))
    (parts / (unreadable.name + ".sha256")).write_text(f"{sha256_file(unreadable)}  {unreadable.name}\n")
    (parts / "part-0001-0000000029-0000000030.h5").write_bytes(os.urandom(4096))  # no checksum record
    (parts / ".part-0000-0000000001-0000000002.h5.123.partial").write_bytes(b"half a file")
    (parts / "merged.h5.partial").write_bytes(b"a merge killed halfway")
    log = Log()
    summary = run(out, source=source, workers=2, segment_frames=2, progress=log)
    said = "\n".join(log.messages)
    assert f"discarding part {flipped}: its bytes do not match the checksum recorded" in said
    assert f"discarding part {truncated}: its bytes do not match the checksum recorded" in said
    assert f"discarding part {unreadable}: it is not a readable part" in said
    assert "part-0001-0000000029-0000000030.h5: it has no checksum record" in said
    assert summary.reused == 2 * (len(kept) - 3)
    run(tmp_path / "reference.h5", source=source, segment_frames=5)
    assert_same_cache(out, tmp_path / "reference.h5")
    assert not parts.exists()


def test_a_second_run_on_the_same_output_is_refused_while_the_first_holds_it(tmp_path):
    import fcntl

    out = tmp_path / "flow.h5"
    parts = tmp_path / "flow.h5.parts"
    parts.mkdir()
    with open(parts / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        with pytest.raises(InputError, match="another `bevmod flow` is writing this output"):
            run(out)
    run(out)
