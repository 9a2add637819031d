"""Ranger against the original (pytorch_ranger), its state round trip, and the learning-rate schedules."""

from __future__ import annotations

import io

import pytest
import torch
from pytorch_ranger import Ranger as ReferenceRanger

from bevmod_train.optim import lr_factor
from bevmod_train.ranger import Ranger

# pytorch_ranger uses addcmul_/add_ overloads that current PyTorch deprecates (a UserWarning).
reference_warnings = pytest.mark.filterwarnings("ignore:This overload of:UserWarning")


def _problem(seed: int = 0) -> tuple[torch.nn.Module, torch.Tensor, torch.Tensor]:
    """A small regression net: enough parameters, shapes and steps to exercise every branch."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    x, y = torch.randn(32, 5), torch.randn(32, 2)
    return net, x, y


def _step(net: torch.nn.Module, opt: torch.optim.Optimizer, x: torch.Tensor, y: torch.Tensor, i: int) -> None:
    opt.zero_grad()
    batch = slice(i % 4 * 8, i % 4 * 8 + 8)
    torch.nn.functional.mse_loss(net(x[batch]), y[batch]).backward()
    opt.step()


@reference_warnings
@pytest.mark.parametrize("weight_decay", [0.0, 0.01])
def test_ranger_matches_the_original_step_for_step(weight_decay):
    ours, x, y = _problem()
    theirs, _, _ = _problem()
    opt_ours = Ranger(ours.parameters(), lr=3e-3, weight_decay=weight_decay)
    opt_theirs = ReferenceRanger(theirs.parameters(), lr=3e-3, weight_decay=weight_decay)
    moved = False
    for i in range(20):  # rectification starts at step 6, Lookahead syncs at 6, 12, 18
        before = [p.detach().clone() for p in ours.parameters()]
        _step(ours, opt_ours, x, y, i)
        _step(theirs, opt_theirs, x, y, i)
        for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7, msg=f"step {i + 1}")
        moved = moved or any(not torch.equal(a, b) for a, b in zip(before, ours.parameters(), strict=True))
    assert moved
    for p_ours, p_theirs in zip(ours.parameters(), theirs.parameters(), strict=True):
        torch.testing.assert_close(opt_ours.state[p_ours]["slow_buffer"], opt_theirs.state[p_theirs]["slow_buffer"])


def test_lookahead_resets_fast_weights_to_the_interpolation_every_k_steps():
    net, x, y = _problem()
    opt = Ranger(net.parameters(), lr=1e-2, k=3, alpha=0.5)
    start = [p.detach().clone() for p in net.parameters()]
    for i in range(3):
        _step(net, opt, x, y, i)
    for p, p0 in zip(net.parameters(), start, strict=True):
        # after the third step the weights are the slow weights: halfway between start and the fast weights
        assert torch.equal(p, opt.state[p]["slow_buffer"])
        assert not torch.equal(p, p0)


def test_state_dict_round_trip_continues_exactly_including_lookahead_slow_weights():
    net, x, y = _problem()
    opt = Ranger(net.parameters(), lr=3e-3)
    for i in range(8):  # past one Lookahead sync, between two
        _step(net, opt, x, y, i)

    buffer = io.BytesIO()
    torch.save({"model": net.state_dict(), "optimizer": opt.state_dict()}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    assert all("slow_buffer" in s for s in saved["optimizer"]["state"].values())

    resumed, _, _ = _problem(seed=1)  # other weights: everything must come from the checkpoint
    resumed.load_state_dict(saved["model"])
    opt_resumed = Ranger(resumed.parameters(), lr=3e-3)
    opt_resumed.load_state_dict(saved["optimizer"])
    for i in range(8, 20):
        _step(net, opt, x, y, i)
        _step(resumed, opt_resumed, x, y, i)
    for a, b in zip(net.parameters(), resumed.parameters(), strict=True):
        assert torch.equal(a, b)


def test_invalid_hyperparameters_are_refused():
    params = [torch.nn.Parameter(torch.zeros(2))]
    for bad in ({"lr": 0.0}, {"alpha": 1.5}, {"k": 0}, {"eps": 0.0}):
        with pytest.raises(ValueError):
            Ranger(params, **bad)


def test_flat_cos_is_flat_then_anneals_to_the_floor():
    f = lr_factor("flat_cos", total_steps=100, warmup_steps=0, min_factor=0.01)
    assert f(0) == f(71) == 1.0
    assert 0.01 < f(86) < 1.0
    assert f(99) == pytest.approx(0.01)
    assert all(f(i) >= f(i + 1) for i in range(99))


def test_cosine_warms_up_linearly_then_decays():
    f = lr_factor("cosine", total_steps=100, warmup_steps=10, min_factor=0.0)
    assert [f(i) for i in range(3)] == pytest.approx([0.1, 0.2, 0.3])
    assert f(9) == pytest.approx(1.0) and f(10) == pytest.approx(1.0)
    assert f(55) == pytest.approx(0.5, abs=0.02)
    assert f(99) == pytest.approx(0.0)


def test_constant_schedule():
    f = lr_factor("constant", total_steps=10, warmup_steps=0, min_factor=0.0)
    assert {f(i) for i in range(10)} == {1.0}
