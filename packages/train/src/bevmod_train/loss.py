"""Weighted binary cross-entropy per output channel, weighted from the training split's class frequencies.

Moving vehicles cover a fraction of a percent of the BEV grid, so an unweighted
loss learns "nothing moves". Each channel c (moving, static, ...) gets a weight
for its positive and its negative cells from the fraction p_c of positive cells
in the training split, by ENet's rule (Paszke et al., 2016):
``w = 1 / ln(1.02 + p)``. It is bounded (at most 1 / ln 1.02 ≈ 50.5 for a class
that never occurs), so a rare class pulls hard without drowning the rest in
false positives, which an inverse-frequency weight (p ≈ 0.002 gives ~500) does.
The weights are stored in the run (``run.json``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 (PyTorch's own convention)

ENET_C = 1.02


@dataclass(frozen=True)
class ChannelWeights:
    """Per output channel: the fraction of positive cells and the weights of positive and negative cells."""

    channels: tuple[str, ...]
    positive_fraction: tuple[float, ...]
    positive: tuple[float, ...]
    negative: tuple[float, ...]

    @classmethod
    def from_frequencies(cls, channels: tuple[str, ...], positive_fraction: tuple[float, ...]) -> ChannelWeights:
        return cls(
            channels=channels,
            positive_fraction=positive_fraction,
            positive=tuple(1 / math.log(ENET_C + p) for p in positive_fraction),
            negative=tuple(1 / math.log(ENET_C + 1 - p) for p in positive_fraction),
        )

    def prior_logits(self) -> tuple[float, ...]:
        """Per channel, the constant logit that minimises this loss over the training split.

        Minimising ``w+ p (-log q) + w- (1 - p) (-log(1 - q))`` over q gives
        ``q = w+ p / (w+ p + w- (1 - p))``. Starting the network's output bias
        there (the prior initialisation of Lin et al., RetinaNet, 2017) spares
        the first epochs the work of learning how rare each class is.
        """
        return tuple(
            math.log(max(wp * p, 1e-12) / (wn * (1 - p)))
            for p, wp, wn in zip(self.positive_fraction, self.positive, self.negative, strict=True)
        )

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {
            name: {"positive_fraction": f, "positive_weight": wp, "negative_weight": wn}
            for name, f, wp, wn in zip(self.channels, self.positive_fraction, self.positive, self.negative, strict=True)
        }


class WeightedBCE(torch.nn.Module):
    """Mean over cells of the weighted BCE of each channel, averaged over channels."""

    def __init__(self, weights: ChannelWeights):
        super().__init__()
        self.positive: torch.Tensor
        self.negative: torch.Tensor
        self.register_buffer("positive", torch.tensor(weights.positive, dtype=torch.float32).view(1, -1, 1, 1))
        self.register_buffer("negative", torch.tensor(weights.negative, dtype=torch.float32).view(1, -1, 1, 1))

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        weight = self.negative + (self.positive - self.negative) * target
        return F.binary_cross_entropy_with_logits(logits.float(), target, weight=weight)
