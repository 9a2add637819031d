"""Ranger: RAdam (Liu et al., 2019) wrapped in Lookahead (Zhang et al., 2019), the paper's optimiser.

Written here rather than imported so that its state dict is plain tensors and
ints (it loads with ``weights_only=True``) and so that it runs on current
PyTorch without deprecated calls. It follows Less Wright's original Ranger
(``pytorch_ranger.Ranger``, version 9.3.19) step for step — the tests check
that — including its defaults: betas (0.95, 0.999), eps 1e-5, the RAdam
rectification threshold of 5, Lookahead every k = 6 steps with alpha = 0.5,
and weight decay applied to the weights (times lr) before the update.

The Lookahead slow weights live in the per-parameter state (``slow_buffer``),
so ``state_dict()`` / ``load_state_dict()`` carry them and a resumed run
continues exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch.optim import Optimizer


class Ranger(Optimizer):
    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
        lr: float = 1e-3,
        alpha: float = 0.5,
        k: int = 6,
        rectify_threshold: float = 5.0,
        betas: tuple[float, float] = (0.95, 0.999),
        eps: float = 1e-5,
        weight_decay: float = 0.0,
    ):
        if not lr > 0:
            raise ValueError(f"learning rate must be > 0, got {lr}")
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"Lookahead alpha must be in [0, 1], got {alpha}")
        if not k >= 1:
            raise ValueError(f"Lookahead k must be >= 1, got {k}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        defaults = dict(
            lr=lr,
            alpha=alpha,
            k=k,
            rectify_threshold=rectify_threshold,
            betas=betas,
            eps=eps,
            weight_decay=weight_decay,
        )
        super().__init__(params, defaults)

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                if p.grad.is_sparse:
                    raise RuntimeError("Ranger does not support sparse gradients")
                grad = p.grad.float()
                state = self.state[p]
                if not state:
                    state["step"] = 0
                    state["exp_avg"] = torch.zeros_like(p, dtype=torch.float32)
                    state["exp_avg_sq"] = torch.zeros_like(p, dtype=torch.float32)
                    state["slow_buffer"] = p.detach().clone()
                exp_avg, exp_avg_sq = state["exp_avg"], state["exp_avg_sq"]
                state["step"] += 1
                t = state["step"]

                # Adam's moment estimates.
                exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                exp_avg.mul_(beta1).add_(grad, alpha=1 - beta1)

                # RAdam: rectify the adaptive step once the variance estimate is trustworthy (rho_t > threshold);
                # before that, take a bias-corrected momentum step.
                rho_inf = 2 / (1 - beta2) - 1
                beta2_t = beta2**t
                rho_t = rho_inf - 2 * t * beta2_t / (1 - beta2_t)
                weights = p.float()
                if group["weight_decay"] != 0:
                    weights.mul_(1 - group["weight_decay"] * group["lr"])
                if rho_t > group["rectify_threshold"]:
                    rect = math.sqrt(
                        (1 - beta2_t) * (rho_t - 4) / (rho_inf - 4) * (rho_t - 2) / rho_t * rho_inf / (rho_inf - 2)
                    )
                    step_size = rect / (1 - beta1**t)
                    weights.addcdiv_(exp_avg, exp_avg_sq.sqrt().add_(group["eps"]), value=-step_size * group["lr"])
                else:
                    weights.add_(exp_avg, alpha=-group["lr"] / (1 - beta1**t))
                p.copy_(weights)

                # Lookahead: every k steps pull the slow weights towards the fast ones and restart from there.
                if t % group["k"] == 0:
                    slow = state["slow_buffer"]
                    slow.add_(p - slow, alpha=group["alpha"])
                    p.copy_(slow)
        return loss
