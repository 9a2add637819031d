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
    def from_frequencies(
        cls, channels: tuple[str, ...], positive_fraction: tuple[float, ...], c: float = ENET_C
    ) -> ChannelWeights:
        """ENet's ``1 / ln(c + p)``: the larger ``c``, the less a rare class is weighted up (at most ``1 / ln c``)."""
        return cls(
            channels=channels,
            positive_fraction=positive_fraction,
            positive=tuple(1 / math.log(c + p) for p in positive_fraction),
            negative=tuple(1 / math.log(c + 1 - p) for p in positive_fraction),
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

    def forward(
        self, logits: torch.Tensor, target: torch.Tensor, cell_weight: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``cell_weight`` (B, rows, cols), if given, multiplies every channel's weight of each cell."""
        weight = self.negative + (self.positive - self.negative) * target
        if cell_weight is not None:
            weight = weight * cell_weight.unsqueeze(1)
        return F.binary_cross_entropy_with_logits(logits.float(), target, weight=weight)


class DepthLoss(torch.nn.Module):
    """Cross-entropy of the lift's depth distributions against projected LiDAR returns, where there are returns.

    The target of a depth-net pixel (stride 4, centred on input pixel 4 j) is the
    nearest return within its 4 x 4 input pixels; it is split between the two
    bin centres around it in proportion to its distance from each (a soft
    one-hot), so the expected depth can be learned finer than a bin. Pixels
    with no return, and returns beyond the last bin centre, take no part: the
    loss is the mean over the pixels that have a target (0 when none has).
    """

    def __init__(self, bin_centres: torch.Tensor, stride: int = 4):
        super().__init__()
        self.stride = stride
        self.centres: torch.Tensor
        self.register_buffer("centres", bin_centres.float().clone(), persistent=False)

    def targets(self, depth: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """(B, h, w) nearest return per depth-net pixel from input-size depth (B, H, W), 0 = none."""
        s, (h, w) = self.stride, size
        inf = torch.full_like(depth, float("inf"))
        nearest = torch.where(depth > 0, depth, inf)
        # Windows [s j - s/2, s j + s/2): shift by s/2, then pad or crop to exactly s * (h, w).
        padded = F.pad(nearest, (s // 2, 0, s // 2, 0), value=float("inf"))[:, : s * h, : s * w]
        padded = F.pad(padded, (0, s * w - padded.shape[2], 0, s * h - padded.shape[1]), value=float("inf"))
        pooled = padded.reshape(depth.shape[0], h, s, w, s).amin(dim=(2, 4))
        return torch.where(torch.isinf(pooled), torch.zeros_like(pooled), pooled)

    def forward(self, logits: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        target = self.targets(depth.float(), (logits.shape[-2], logits.shape[-1]))
        first, step = self.centres[0], self.centres[1] - self.centres[0]
        position = (target - first) / step  # in bins, 0 at the first centre
        valid = (target > 0) & (position >= 0) & (position <= len(self.centres) - 1)
        if not valid.any():
            return logits.float().sum() * 0.0  # keeps the graph; nothing to learn from in this batch
        position = position.clamp(0, len(self.centres) - 1)
        lower = position.floor().long().clamp(max=len(self.centres) - 2)
        upper_share = (position - lower).unsqueeze(1)
        soft = torch.zeros_like(logits, dtype=torch.float32)
        soft.scatter_(1, lower.unsqueeze(1), 1.0 - upper_share)
        soft.scatter_add_(1, (lower + 1).unsqueeze(1), upper_share)
        cross_entropy = -(soft * F.log_softmax(logits.float(), dim=1)).sum(dim=1)
        return cross_entropy[valid].mean()


def soft_dice_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """1 - the soft Dice coefficient of each channel over the whole batch, averaged over channels.

    A differentiable stand-in for the IoU the runs are judged by (Milletari et al., V-Net, 2016): it counts
    every positive cell of the batch together, so a rare class is neither drowned nor over-predicted.
    """
    prob = torch.sigmoid(logits.float())
    dims = (0, 2, 3)
    overlap = (prob * target).sum(dim=dims)
    total = prob.sum(dim=dims) + target.sum(dim=dims)
    return (1 - (2 * overlap + eps) / (total + eps)).mean()
