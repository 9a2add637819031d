"""LiDAR depth as a training target: returns moved to the input size, pooled to the depth net's pixels, the loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bevmod_core.grid import BEVGrid
from bevmod_model.views import depth_bin_centres
from bevmod_train.data import sparse_at_size
from bevmod_train.loss import DepthLoss

CENTRES = depth_bin_centres(BEVGrid(cell=0.5), 1.65, 48)  # 62.5 m / 48: 1.30 m wide bins


def test_returns_keep_the_nearest_per_input_pixel():
    depth = np.zeros((8, 8), np.float32)
    depth[0, 0], depth[1, 1] = 12.0, 9.0  # both inside input pixel (0, 0) at half the size
    depth[7, 6] = 30.0
    small = sparse_at_size(depth, (4, 4))
    assert small[0, 0] == 9.0 and small[3, 3] == 30.0 and np.count_nonzero(small) == 2


def test_the_depth_net_pixel_takes_the_nearest_return_of_its_window_centred_on_it():
    loss = DepthLoss(CENTRES, stride=4)
    depth = torch.zeros(1, 8, 12)
    depth[0, 1, 1] = 20.0  # window of pixel (0, 0): input rows and columns -2 .. 1
    depth[0, 1, 2] = 15.0  # column 2 belongs to pixel (0, 1), whose window is columns 2 .. 5
    depth[0, 1, 5], depth[0, 5, 9] = 18.0, 40.0  # 18 shares pixel (0, 1) with the nearer 15; (1, 2) is rows 2 .. 5
    target = loss.targets(depth, (2, 3))
    assert target.tolist() == [[[20.0, 15.0, 0.0], [0.0, 0.0, 40.0]]]


def test_the_loss_ignores_pixels_without_a_return():
    loss = DepthLoss(CENTRES, stride=4)
    logits = torch.randn(1, 48, 2, 3, requires_grad=True)
    depth = torch.zeros(1, 8, 12)
    depth[0, 0, 0] = 10.0  # only depth-net pixel (0, 0) has a target
    value = loss(logits, depth)
    value.backward()
    assert logits.grad[0, :, 0, 0].abs().sum() > 0
    grad = logits.grad.clone()
    grad[0, :, 0, 0] = 0
    assert grad.abs().sum() == 0  # no return: no part in the loss
    # The pixels without a target can hold anything: the loss is the same.
    other = logits.detach().clone()
    other[0, :, 1] = 100 * torch.randn(48, 3)
    assert loss(other, depth).item() == pytest.approx(value.item())
    assert loss(logits, torch.zeros(1, 8, 12)).item() == 0.0  # nothing anywhere: zero, not NaN


def test_a_return_between_two_bin_centres_is_shared_by_both():
    loss = DepthLoss(CENTRES, stride=1)
    step = float(CENTRES[1] - CENTRES[0])
    z = float(CENTRES[10]) + 0.25 * step  # a quarter of the way from centre 10 to centre 11
    depth = torch.full((1, 1, 1), z)
    # The best logits put 3/4 on bin 10 and 1/4 on bin 11: the loss is then the entropy of that split.
    best = torch.full((1, 48, 1, 1), -1e4)
    best[0, 10], best[0, 11] = math.log(0.75), math.log(0.25)
    entropy = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    assert loss(best, depth).item() == pytest.approx(entropy, rel=1e-5)
    worse = best.clone()
    worse[0, 10], worse[0, 11] = math.log(0.25), math.log(0.75)
    assert loss(worse, depth).item() > loss(best, depth).item()
