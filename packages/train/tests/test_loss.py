"""The class-frequency weights, the weighted BCE against its formula, and the IoU counter."""

from __future__ import annotations

import math

import pytest
import torch

from bevmod_train.loss import ChannelWeights, WeightedBCE, soft_dice_loss
from bevmod_train.metrics import IoUCounter


def test_enet_weights_from_frequencies():
    weights = ChannelWeights.from_frequencies(("moving", "static"), (0.002, 0.02))
    assert weights.positive[0] == pytest.approx(1 / math.log(1.022))
    assert weights.negative[0] == pytest.approx(1 / math.log(2.018))
    assert weights.positive[0] > weights.positive[1] > weights.negative[1]
    assert max(ChannelWeights.from_frequencies(("never",), (0.0,)).positive) == pytest.approx(1 / math.log(1.02))
    assert weights.to_dict()["moving"]["positive_fraction"] == 0.002
    # a larger c weights the rare class up less, bounded by 1 / ln c
    softer = ChannelWeights.from_frequencies(("moving", "static"), (0.002, 0.02), c=1.1)
    assert softer.positive[0] == pytest.approx(1 / math.log(1.102)) and softer.negative[0] == pytest.approx(
        1 / math.log(2.098)
    )
    assert softer.positive[0] / softer.negative[0] < weights.positive[0] / weights.negative[0]


def test_weighted_bce_against_its_formula():
    weights = ChannelWeights.from_frequencies(("moving", "static"), (0.1, 0.3))
    logits = torch.tensor([[[[2.0, -1.0]], [[0.5, 0.0]]]])  # (1, 2, 1, 2)
    target = torch.tensor([[[[1.0, 0.0]], [[0.0, 1.0]]]])
    expected = 0.0
    for c in range(2):
        for j in range(2):
            p, y = torch.sigmoid(logits[0, c, 0, j]).item(), target[0, c, 0, j].item()
            w = weights.positive[c] if y else weights.negative[c]
            expected += -w * (y * math.log(p) + (1 - y) * math.log(1 - p))
    assert WeightedBCE(weights)(logits, target).item() == pytest.approx(expected / 4)


def test_cell_weights_multiply_both_channels_of_their_cells():
    weights = ChannelWeights.from_frequencies(("moving", "static"), (0.1, 0.3))
    logits, target = torch.randn(2, 2, 3, 4), (torch.rand(2, 2, 3, 4) > 0.5).float()
    cell_weight = torch.ones(2, 3, 4)
    cell_weight[1, 2, 3] = 5.0
    bce = WeightedBCE(weights)
    per_cell = torch.stack([bce(logits[b : b + 1, :, i : i + 1, j : j + 1], target[b : b + 1, :, i : i + 1, j : j + 1])
                            for b in range(2) for i in range(3) for j in range(4)])  # fmt: skip
    per_cell[-1] *= 5.0  # cell (1, 2, 3), the last of the loop
    assert bce(logits, target, cell_weight).item() == pytest.approx(per_cell.mean().item(), rel=1e-6)
    assert bce(logits, target, torch.ones(2, 3, 4)).item() == pytest.approx(bce(logits, target).item())


def test_iou_counter_sums_over_batches_and_leaves_an_empty_channel_undefined():
    counter = IoUCounter(2, torch.device("cpu"))
    logits = torch.tensor([[[[5.0, 5.0, -5.0]], [[-5.0, -5.0, -5.0]]]])
    target = torch.tensor([[[[1.0, 0.0, 1.0]], [[0.0, 0.0, 0.0]]]])
    counter.update(logits, target, torch.tensor(0.5))
    counter.update(logits, target, torch.tensor(1.5))
    # moving: 1 of 3 cells; static: nothing to find and nothing found, 0/0 (as in bevmod eval)
    assert counter.iou() == [pytest.approx(1 / 3), None]
    assert counter.loss() == pytest.approx(1.0)
    # Every threshold from 0.01 to 0.99 gives the same 1/3 (the third cell's logit is below them all): the lowest wins.
    assert counter.score_histogram(0).best_threshold() == (0.01, pytest.approx(1 / 3))


def test_soft_dice_is_zero_for_a_perfect_prediction_and_counts_the_whole_batch():
    target = torch.zeros(2, 2, 4, 4)
    target[0, 0, 1, 1] = 1  # one moving cell in the batch, no static one
    perfect = torch.where(target > 0, 30.0, -30.0)
    assert soft_dice_loss(perfect, target).item() == pytest.approx(0.0, abs=1e-6)
    nothing = torch.full_like(target, -30.0)
    # moving: 1 - (0 + 1) / (1 + 1) = 0.5 with the smoothing term 1; static: nothing there, nothing said: 0
    assert soft_dice_loss(nothing, target).item() == pytest.approx(0.25, abs=1e-6)
