"""Shards: a deterministic split of the drives, shards side by side on one parts folder, and a merge that makes
the same cache as one run; the locks that keep a merge and its shards apart; the workers option."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import pytest
from flow_frames import DyingTexture, SlidingTexture
from test_stage import assert_same_cache, run

from bevmod_core.errors import ConfigError, InputError, WorkerDiedError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.parts import PartsFolder
from bevmod_flow import FlowConfig, Shard
from bevmod_flow.compute import SegmentWorker
from bevmod_flow.plan import plan_segments

DRIVES = {f"2011_09_26_drive_{i:04d}_sync": n for i, n in enumerate([9, 4, 7, 3, 6], start=1)}
SOURCE = partial(SlidingTexture, drives=DRIVES)


# Parsing and the split rule are tested in packages/core/tests/test_shards.py.


def test_a_shard_takes_its_share_of_the_drives_by_their_frames_with_flow(tmp_path):
    # frames with flow (all but a drive's first): 0001 8, 0003 6, 0005 5, 0002 3, 0004 2; largest first to the lightest
    shares = [run(tmp_path / "flow.h5", source=SOURCE, shard=Shard(k, 3)) for k in (1, 2, 3)]
    assert [(s.drives, s.frames) for s in shares] == [(1, 8), (2, 8), (2, 8)]


def test_shards_then_a_merge_make_the_same_cache_as_one_run(tmp_path):
    out = tmp_path / "flow.h5"
    shards = [Shard(k, 3) for k in (1, 2, 3)]
    first = run(out, source=SOURCE, shard=shards[0])
    assert first.shard == shards[0] and first.size_bytes == 0 and not out.exists()
    with pytest.raises(InputError, match=r"cannot merge: \d+ frames of \d+ drives have no part yet.*--shard K/N"):
        run(out, source=SOURCE, merge_only=True)
    frames = first.frames
    for shard in shards[1:]:
        frames += run(out, source=SOURCE, shard=shard, workers=2).frames
    assert frames == sum(n - 1 for n in DRIVES.values())
    assert run(out, source=SOURCE, shard=shards[1]).computed == 0  # a shard rerun reuses its parts
    merged = run(out, source=SOURCE, merge_only=True)
    assert (merged.computed, merged.reused) == (0, frames) and not (tmp_path / "flow.h5.parts").exists()
    run(tmp_path / "one.h5", source=SOURCE, segment_frames=4)
    assert_same_cache(out, tmp_path / "one.h5")
    with FlowCacheReader(out) as a, FlowCacheReader(tmp_path / "one.h5") as b:
        assert a.artifact_id == b.artifact_id and a.frames() == b.frames()


def test_an_unsharded_run_finishes_what_the_shards_left(tmp_path):
    out = tmp_path / "flow.h5"
    run(out, source=SOURCE, shard=Shard(2, 2))
    summary = run(out, source=SOURCE)
    assert summary.reused > 0 and summary.computed > 0 and summary.computed + summary.reused == summary.frames
    run(tmp_path / "one.h5", source=SOURCE)
    assert_same_cache(out, tmp_path / "one.h5")


def test_a_merge_waits_for_running_shards_and_shards_for_a_running_merge(tmp_path):
    out = tmp_path / "flow.h5"
    with PartsFolder(out, "flow", lock_name=Shard(1, 2).lock_name):  # shard 1/2 is running
        run(out, source=SOURCE, shard=Shard(2, 2))  # its sibling runs beside it
        with pytest.raises(InputError, match="another `bevmod flow` is writing this output"):
            run(out, source=SOURCE, shard=Shard(1, 2))  # the same shard twice
        with pytest.raises(InputError, match="another `bevmod flow` is writing this output"):
            run(out, source=SOURCE, merge_only=True)
    busy = pytest.raises(InputError, match="another `bevmod flow` is writing this output")
    with PartsFolder(out, "flow"), busy:  # a merge (or an unsharded run) is running
        run(out, source=SOURCE, shard=Shard(1, 2))


def test_shard_and_merge_together_and_bad_workers_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="not both"):
        run(tmp_path / "flow.h5", source=SOURCE, shard=Shard(1, 2), merge_only=True)
    for workers in (-1, 0, 1.5, True):
        with pytest.raises(ConfigError, match="workers must be a whole number >= 1"):
            run(tmp_path / "flow.h5", source=SOURCE, workers=workers)
    assert not list(tmp_path.iterdir())


class CountingTexture(SlidingTexture):
    """Counts the frames decoded (in this process)."""

    decoded: list[tuple[str, int]] = []  # noqa: RUF012  # shared on purpose: the test reads it

    def image(self, drive, frame):
        CountingTexture.decoded.append((drive, frame))
        return super().image(drive, frame)


def test_each_frame_is_decoded_once_even_across_segments():
    source = CountingTexture(drives=DRIVES)
    todo = {d: list(range(1, n)) for d, n in DRIVES.items()}
    segments = plan_segments(todo, sorted(DRIVES), size=2)
    worker = SegmentWorker(lambda: source, FlowConfig())
    CountingTexture.decoded.clear()
    results = list(worker.run(segments))
    worker.close()
    assert [r[0] for r in results] == segments and all(len(r[1]) == len(r[0].frames) for r in results)
    assert sorted(CountingTexture.decoded) == sorted((d, f) for d, n in DRIVES.items() for f in range(n))


def test_the_parts_of_other_shards_are_left_alone(tmp_path: Path):
    out = tmp_path / "flow.h5"
    run(out, source=SOURCE, shard=Shard(1, 2))
    before = sorted(p.name for p in (tmp_path / "flow.h5.parts").glob("part-*.h5"))
    # Shard 2 with other settings and --force discards nothing of shard 1's.
    run(out, source=SOURCE, shard=Shard(2, 2), config=FlowConfig(preset="fast"), force=True)
    after = sorted(p.name for p in (tmp_path / "flow.h5.parts").glob("part-*.h5"))
    assert set(before) <= set(after)


def test_a_worker_killed_by_the_system_is_one_line_naming_its_drive_and_the_finished_parts_stay(tmp_path):
    out = tmp_path / "flow.h5"
    with pytest.raises(WorkerDiedError) as caught:
        run(out, source=DyingTexture, workers=2, segment_frames=2)
    line = caught.value.one_line()
    assert "a worker process died" in line and "rerun to resume" in line and "\n" not in line
    assert "drive 2011_09_26_drive_000" in line and not out.exists()
    summary = run(out)  # the same frames from a source that does not die: the finished parts are reused
    assert summary.reused > 0
