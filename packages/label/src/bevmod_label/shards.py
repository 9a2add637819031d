"""`--shard K/N`: a deterministic split of the drives, so that N machines label one dataset side by side.

The rule (longest drive first, to the least loaded shard): the drives that
match ``--drives`` are sorted by their number of frames, most first (ties by
name), and each in turn goes to the shard holding the fewest frames so far
(ties to the lowest shard number). It depends only on the drives' names and
frame counts, so every machine computes the same split, and the shards'
frame totals differ by at most one drive's frames (KITTI raw drives range
from about 100 to 4,500 frames, so a split by count alone can leave one shard
with several times another's work).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from bevmod_core.errors import BevmodError, ConfigError
from bevmod_core.kitti import KittiDrive


@dataclass(frozen=True)
class Shard:
    index: int  # 1-based
    count: int

    def __post_init__(self) -> None:
        if not 1 <= self.index <= self.count:
            raise ConfigError(f"shard {self.index}/{self.count}: need 1 <= K <= N in --shard K/N")

    @classmethod
    def parse(cls, text: str) -> Shard:
        match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
        if not match:
            raise ConfigError(f"--shard {text!r} is not K/N", hint="e.g. --shard 2/8 for the second of 8 shards")
        return cls(int(match.group(1)), int(match.group(2)))

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"

    @property
    def lock_name(self) -> str:
        """Each shard holds a lock of its own in the shared parts folder (`bevmod_core.parts.PartsFolder`)."""
        return f"lock-{self.index}-of-{self.count}"

    def select(self, drives: list[KittiDrive]) -> list[KittiDrive]:
        """This shard's drives, in the order given."""
        assigned = assign_shards(drives, self.count)
        return [d for d in drives if assigned[d.name] == self.index]


def assign_shards(drives: list[KittiDrive], count: int) -> dict[str, int]:
    """Drive name -> shard number (1..count), by the rule in the module's docstring."""
    frames = {d.name: _frames(d) for d in drives}
    load = [0] * count
    assigned = {}
    for name in sorted(frames, key=lambda n: (-frames[n], n)):
        shard = min(range(count), key=lambda k: (load[k], k))
        assigned[name] = shard + 1
        load[shard] += frames[name]
    return assigned


def _frames(drive: KittiDrive) -> int:
    try:
        return drive.num_frames
    except BevmodError:  # a drive whose timestamps cannot be read still gets a shard, which reports it
        return 0
