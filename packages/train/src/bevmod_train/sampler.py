"""The training sampler: PyTorch's DistributedSampler, with each index tagged by its epoch.

The tag lets `FrameDataset` seed a sample's augmentation with (seed, epoch,
index) inside any data-loader worker, persistent or not, so the augmentation
depends on nothing but the configuration and the epoch. With one process it
is DistributedSampler with one replica: the same shuffle either way.
"""

from __future__ import annotations

from collections.abc import Iterator, Sized

from torch.utils.data import DistributedSampler, Sampler


class EpochSampler(Sampler[tuple[int, int]]):
    def __init__(self, dataset: Sized, rank: int, world: int, seed: int):
        self.inner: DistributedSampler = DistributedSampler(
            dataset,  # type: ignore[arg-type]  # any Sized does: it only takes len()
            num_replicas=world,
            rank=rank,
            shuffle=True,
            seed=seed,
        )
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        self.inner.set_epoch(epoch)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return ((self.epoch, index) for index in self.inner)

    def __len__(self) -> int:
        return len(self.inner)
