"""Validation metrics: IoU per channel over the whole split (sum of intersections over sum of unions)."""

from __future__ import annotations

import torch

THRESHOLD = 0.5  # on the sigmoid of the logits


class IoUCounter:
    """Accumulates per-channel intersection and union, and the loss, over validation batches."""

    def __init__(self, channels: int, device: torch.device):
        self.intersection = torch.zeros(channels, dtype=torch.float64, device=device)
        self.union = torch.zeros(channels, dtype=torch.float64, device=device)
        self.loss_sum = torch.zeros((), dtype=torch.float64, device=device)
        self.samples = torch.zeros((), dtype=torch.float64, device=device)

    @torch.no_grad()
    def update(self, logits: torch.Tensor, target: torch.Tensor, loss: torch.Tensor) -> None:
        predicted = logits.float() > 0  # sigmoid(x) > 0.5
        truth = target > THRESHOLD
        self.intersection += (predicted & truth).sum(dim=(0, 2, 3)).double()
        self.union += (predicted | truth).sum(dim=(0, 2, 3)).double()
        self.loss_sum += loss.detach().double() * logits.shape[0]
        self.samples += logits.shape[0]

    def tensors(self) -> list[torch.Tensor]:
        """The counters, for summing over processes (all_reduce) before `iou` and `loss`."""
        return [self.intersection, self.union, self.loss_sum, self.samples]

    def iou(self) -> list[float]:
        """IoU per channel; a channel empty in both prediction and truth counts as 1 (nothing to find, none found)."""
        return [1.0 if u == 0 else float(i / u) for i, u in zip(self.intersection, self.union, strict=True)]

    def loss(self) -> float:
        return float(self.loss_sum / self.samples) if self.samples > 0 else float("nan")
