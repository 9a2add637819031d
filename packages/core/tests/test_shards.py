"""`--shard K/N`: parsing and refusals, and the split (largest drive first, to the least loaded shard) that the label
and flow stages both use; their own tests show the shards merging into the artifact of one run."""

from __future__ import annotations

import pytest

from bevmod_core.errors import ConfigError
from bevmod_core.shards import Shard, assign_shards


def test_parsing_printing_and_the_lock_name():
    assert Shard.parse("2/4") == Shard(2, 4) and str(Shard.parse(" 1 / 1 ")) == "1/1"
    assert Shard(2, 4).lock_name == "lock-2-of-4"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("3", "--shard '3' is not K/N"),
        ("a/b", "is not K/N"),
        ("-1/4", "is not K/N"),
        ("0/4", r"shard 0/4: need 1 <= K <= N"),
        ("5/4", r"shard 5/4: need 1 <= K <= N"),
        ("2/0", r"shard 2/0: need 1 <= K <= N"),
    ],
)
def test_a_bad_shard_is_a_config_error(text, message):
    with pytest.raises(ConfigError, match=message):
        Shard.parse(text)


def test_a_shard_out_of_range_is_refused_however_it_is_made():
    with pytest.raises(ConfigError, match="need 1 <= K <= N"):
        Shard(3, 2)


def test_the_split_is_largest_drive_first_to_the_least_loaded_shard():
    frames = [100, 4500, 300, 1200, 800, 2500, 150, 1200, 600]
    sizes = {f"2011_09_26_drive_{i:04d}_sync": n for i, n in enumerate(frames, start=1)}
    assigned = assign_shards(sizes, 3)
    assert assigned == assign_shards(dict(reversed(sizes.items())), 3)  # the order drives are found in does not matter
    load = {k: sum(n for d, n in sizes.items() if assigned[d] == k) for k in (1, 2, 3)}
    # 4500 -> 1; 2500 -> 2; 1200 (0004) -> 3; 1200 (0008) -> 3; 800 -> 3; 600 -> 2; 300 -> 2; 150 -> 3; 100 -> 3
    assert load == {1: 4500, 2: 3400, 3: 3450}
    assert [Shard(k, 3).drives(sizes) for k in (1, 2, 3)] == [
        sorted(d for d in sizes if assigned[d] == k) for k in (1, 2, 3)
    ]


def test_the_split_covers_every_drive_once_balancing_frames():
    sizes = {f"drive_{i:03d}": n for i, n in enumerate([1100, 800, 300, 300, 250, 120, 110, 100, 90, 80, 77, 20])}
    for count in (1, 2, 3, 5, 12, 15):
        shares = [Shard(k, count).drives(sizes) for k in range(1, count + 1)]
        assert sorted(d for share in shares for d in share) == sorted(sizes)
        assert all(share == sorted(share) for share in shares)
        assert shares == [Shard(k, count).drives(dict(reversed(sizes.items()))) for k in range(1, count + 1)]
        loads = [sum(sizes[d] for d in share) for share in shares]
        # Largest-first onto the lightest shard: no shard exceeds the mean by more than one drive's frames.
        assert max(loads) <= sum(loads) / count + max(sizes.values())
    assert [sum(sizes[d] for d in Shard(k, 3).drives(sizes)) for k in (1, 2, 3)] == [1120, 1100, 1127]


def test_ties_go_by_name_and_then_to_the_lowest_shard():
    assert assign_shards({"b": 10, "a": 10, "c": 10}, 2) == {"a": 1, "b": 2, "c": 1}
    # a drive of 0 frames (the label stage's count for one it cannot read) adds no load: it still gets a shard
    assert assign_shards({"z": 0, "y": 0, "x": 5}, 2) == {"x": 1, "y": 2, "z": 2}


def test_more_shards_than_drives_leaves_some_empty():
    sizes = {"a": 10, "b": 10}
    assert [Shard(k, 4).drives(sizes) for k in (1, 2, 3, 4)] == [["a"], ["b"], [], []]
