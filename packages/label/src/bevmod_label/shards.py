"""`--shard K/N` over KITTI drives: the split of `bevmod_core.shards` (largest drive first, to the least loaded shard)
by each drive's number of frames."""

from __future__ import annotations

from bevmod_core.errors import BevmodError
from bevmod_core.kitti import KittiDrive
from bevmod_core.shards import Shard


def shard_drives(shard: Shard, drives: list[KittiDrive]) -> list[KittiDrive]:
    """The shard's drives, in the order given."""
    mine = set(shard.drives({d.name: _frames(d) for d in drives}))
    return [d for d in drives if d.name in mine]


def _frames(drive: KittiDrive) -> int:
    try:
        return drive.num_frames
    except BevmodError:  # a drive whose timestamps cannot be read still gets a shard, which reports it
        return 0
