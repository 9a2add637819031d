"""The training state of a run (``state.pt``): what ``--resume`` needs to continue exactly.

Written at the end of every epoch, atomically, after ``last.pt``: the
network's weights, the optimiser's state (for Ranger: the moments, the step
counts and the Lookahead slow weights), the scheduler, the loss scaler, the
random states (torch CPU and CUDA, numpy's and Python's global generators),
the number of epochs done, the best validation result and the metrics history.

The data order needs no state of its own: the sampler's permutation of epoch
e and every sample's augmentation are drawn from generators seeded with
(seed, e), so the epoch number restores them.

Everything is a tensor, a number, a string, a list or a dict, so the file
loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import pickle
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bevmod_core.errors import InputError
from bevmod_model.checkpoint import save_payload

FORMAT = "bevmod.train-state/1"


def random_states() -> dict[str, Any]:
    version, python_state, gauss = random.getstate()
    _, keys, position, has_gauss, cached = np.random.get_state(legacy=True)  # type: ignore[misc]
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "position": int(position),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": version, "state": list(python_state), "gauss": gauss},
    }


def restore_random_states(states: dict[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    if states["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])
    n = states["numpy"]
    np.random.set_state(
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["position"], n["has_gauss"], n["cached_gaussian"])
    )
    p = states["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Atomically (a kill leaves the previous state.pt); a full disk is one line naming state.pt and its size."""
    save_payload(path, {"format": FORMAT, **state})


def load_state(path: Path) -> dict[str, Any]:
    """Read on the CPU (random states must be CPU tensors); weights and optimiser state move when loaded."""
    if not path.is_file():
        raise InputError(
            "no training state to resume from",
            path,
            hint="a run writes state.pt at the end of its first epoch; `bevmod train --resume` of a run stopped "
            "before starts it from epoch 0",
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError) as exc:
        raise InputError(
            f"not a readable training state ({type(exc).__name__})",
            path,
            hint="state.pt is written whole or not at all, so it was damaged afterwards; restore it from a copy, "
            "or train afresh in another folder",
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(f"not a bevmod training state (expected format {FORMAT!r})", path)
    return state
