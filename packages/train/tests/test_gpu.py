"""Training on a CUDA device: fp32 and bf16 autocast runs complete, resume exactly where they stopped, and their
checkpoints load on a CPU."""

from __future__ import annotations

import math

import pytest
import torch
from train_inputs import small_config

from bevmod_model import load_checkpoint
from bevmod_train.run import train

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (benchmarks/gpu_check.py runs it)"),
]


@pytest.mark.parametrize("precision", ["fp32", "bf16", "auto"])
def test_a_run_on_cuda_completes_and_its_checkpoint_loads_on_a_cpu(three_drives, tmp_path, precision):
    config = small_config("lift", device="cuda", precision=precision, batch_size=4)
    result = train(three_drives.labels, three_drives.flow, tmp_path / "run", config)
    assert result.status == "completed" and result.device.startswith("cuda")
    assert result.last is not None
    assert result.last.moving_iou is None or math.isfinite(result.last.moving_iou)
    checkpoint = load_checkpoint(tmp_path / "run" / "best.pt")
    assert all(p.device.type == "cpu" for p in checkpoint.model.parameters())


def test_a_cuda_run_stopped_after_an_epoch_resumes_after_it(three_drives, tmp_path):
    # GPU kernels need not be deterministic, so this checks where the run continues, not its last bits.
    config = small_config("flow", device="cuda", precision="fp32", epochs=3)
    with pytest.raises(KeyboardInterrupt):
        train(three_drives.labels, three_drives.flow, tmp_path / "cut", config, _Stop("epoch 2"))
    lines = []
    resumed = train(three_drives.labels, three_drives.flow, tmp_path / "cut", config, _Stop(None, lines), resume=True)
    assert resumed.status == "completed" and resumed.epochs_done == 3
    assert any("resumed" in line and "after epoch 1 of 3" in line for line in lines)


class _Stop:
    """A progress that interrupts the run as a task starts, as Ctrl-C would."""

    def __init__(self, at: str | None, lines: list[str] | None = None):
        self.at, self.lines = at, lines if lines is not None else []

    def start(self, key, description, total):
        if key == self.at:
            raise KeyboardInterrupt

    def advance(self, key, steps=1):
        pass

    def log(self, message):
        self.lines.append(message)

    def status(self, key, text):
        pass
