"""`--shard K/N`: a deterministic split of the drives, so that N machines run one stage side by side.

The rule (largest drive first, to the least loaded shard): the drives are
sorted by their number of frames, most first (ties by name), and each in
turn goes to the shard holding the fewest frames so far (ties to the lowest
K). It depends only on the drives' names and frame counts, so every machine
computes the same split with no coordination, and the shards' frame totals
differ by at most one drive's frames (KITTI raw drives range from about 100
to 4,500 frames, so a split by count alone can leave one shard with several
times another's work). The label stage counts a drive's frames, the flow
stage its frames with flow; each stage's parts folder merges the shards'
parts into the artifact of one unsharded run.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

from bevmod_core.errors import ConfigError


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (both from 1, as ``--shard K/N`` writes them): a share of the drives."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if not 1 <= self.index <= self.count:
            raise ConfigError(f"shard {self}: need 1 <= K <= N in --shard K/N", hint="shards are numbered 1 to N")

    @classmethod
    def parse(cls, text: str) -> Shard:
        match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
        if not match:
            raise ConfigError(f"--shard {text!r} is not K/N", hint="e.g. --shard 2/8 for the second of 8 shards")
        return cls(int(match[1]), int(match[2]))

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"

    @property
    def lock_name(self) -> str:
        """Each shard holds a lock of its own in the shared parts folder (`bevmod_core.parts.PartsFolder`)."""
        return f"lock-{self.index}-of-{self.count}"

    def drives(self, frames_per_drive: Mapping[str, int]) -> list[str]:
        """This shard's drives, sorted by name, from drive name -> frame count."""
        assigned = assign_shards(frames_per_drive, self.count)
        return sorted(name for name, k in assigned.items() if k == self.index)


def assign_shards(frames_per_drive: Mapping[str, int], count: int) -> dict[str, int]:
    """Drive name -> shard number (1..count), by the rule in the module's docstring."""
    load = [0] * count
    assigned = {}
    for name in sorted(frames_per_drive, key=lambda n: (-frames_per_drive[n], n)):
        k = min(range(count), key=lambda i: (load[i], i))
        assigned[name] = k + 1
        load[k] += frames_per_drive[name]
    return assigned
