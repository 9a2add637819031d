"""Validation metrics: per channel, the cells' confusion over the whole split, and the mean loss.

Counted on the device (one sum per batch), read out as `bevmod_core.metrics.Confusion`,
so an IoU here follows the convention of `bevmod eval`: accumulated over all
cells of all frames, and undefined (None) when nothing is predicted and nothing
is there. The probabilities are also binned (`ScoreHistogram`), so that the
decision threshold with the best validation IoU can be chosen and stored with
the checkpoint.
"""

from __future__ import annotations

import torch

from bevmod_core.metrics import Confusion, ScoreHistogram

BINS = 100  # thresholds tried: 0.01 .. 0.99


class IoUCounter:
    """Accumulates per-channel true/false positives and false negatives, and the loss, over validation batches."""

    def __init__(self, channels: int, device: torch.device, threshold: float = 0.5):
        self.threshold = threshold  # on the sigmoid of the logits
        self.counts = torch.zeros(3, channels, dtype=torch.float64, device=device)  # tp, fp, fn
        self.cells = torch.zeros((), dtype=torch.float64, device=device)
        self.loss_sum = torch.zeros((), dtype=torch.float64, device=device)
        self.samples = torch.zeros((), dtype=torch.float64, device=device)
        self.histograms = torch.zeros(channels, 2, BINS, dtype=torch.float64, device=device)  # positive, negative

    @torch.no_grad()
    def update(self, logits: torch.Tensor, target: torch.Tensor, loss: torch.Tensor | None = None) -> None:
        prob = torch.sigmoid(logits.float())
        predicted = prob >= self.threshold
        truth = target > 0.5
        bins = (prob * BINS).long().clamp(0, BINS - 1)
        for channel in range(prob.shape[1]):
            for side, cells in enumerate((truth[:, channel], ~truth[:, channel])):
                self.histograms[channel, side] += torch.bincount(bins[:, channel][cells], minlength=BINS).double()
        dims = (0, 2, 3)
        self.counts[0] += (predicted & truth).sum(dim=dims).double()
        self.counts[1] += (predicted & ~truth).sum(dim=dims).double()
        self.counts[2] += (~predicted & truth).sum(dim=dims).double()
        self.cells += truth[:, 0].numel()
        if loss is not None:  # the flip-averaged counter (bevmod_train.loop.evaluate) counts no loss
            self.loss_sum += loss.detach().double() * logits.shape[0]
        self.samples += logits.shape[0]

    def tensors(self) -> list[torch.Tensor]:
        """The counters, for summing over processes (all_reduce) before reading them out."""
        return [self.counts, self.cells, self.loss_sum, self.samples, self.histograms]

    def confusions(self) -> list[Confusion]:
        tp, fp, fn = (row.tolist() for row in self.counts.cpu())
        cells = int(self.cells.item())
        return [Confusion(int(t), int(p), int(n), cells - int(t + p + n)) for t, p, n in zip(tp, fp, fn, strict=True)]

    def score_histogram(self, channel: int) -> ScoreHistogram:
        histogram = ScoreHistogram(BINS)
        positives, negatives = self.histograms[channel].cpu().long().numpy()
        histogram.add_counts(positives, negatives)
        return histogram

    def iou(self) -> list[float | None]:
        """IoU per channel; None where the split has no positive cell and none was predicted."""
        return [c.iou for c in self.confusions()]

    def loss(self) -> float:
        return float(self.loss_sum / self.samples) if self.samples > 0 else float("nan")
