"""Two CPU processes with the gloo backend, launched by torchrun as a user would on several GPUs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from torch.utils.data import DataLoader
from train_inputs import small_config

from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_core.progress import NullProgress
from bevmod_core.samples import usable_samples
from bevmod_model import OUTPUT_CHANNELS, load_checkpoint
from bevmod_train.data import FrameDataset, prepare
from bevmod_train.loss import ChannelWeights, WeightedBCE
from bevmod_train.metrics import IoUCounter

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

LAUNCH = """
import json, sys
sys.path.insert(0, {tests!r})
from train_inputs import small_config
from bevmod_train.run import train

summary = train(sys.argv[1], sys.argv[2], sys.argv[3], small_config(batch_size=4))
print("SUMMARY", json.dumps(summary.to_dict()))
"""


def test_two_processes_train_one_run_written_by_rank_0(three_drives, tmp_path):
    script = tmp_path / "launch.py"
    script.write_text(textwrap.dedent(LAUNCH.format(tests=str(Path(__file__).parent))))
    folder = tmp_path / "run"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2", str(script)]
    result = subprocess.run(
        [*command, str(three_drives.labels), str(three_drives.flow), str(folder)],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    summaries = [json.loads(line.split(" ", 1)[1]) for line in result.stdout.splitlines() if line.startswith("SUMMARY")]
    assert len(summaries) == 2 and summaries[0]["processes"] == 2
    assert summaries[0]["status"] == summaries[1]["status"] == "completed"
    assert summaries[0]["last"]["moving_iou"] == summaries[1]["last"]["moving_iou"]

    log = (folder / "log.txt").read_text()
    assert log.count("bevmod train:") == 1 and "over 2 process(es)" in log  # rank 0 alone writes the run
    assert log.count("epoch 2/2:") == 1
    assert json.loads((folder / "run.json").read_text())["processes"] == 2

    # The validation figures, summed over both processes' shares, are those of rank 0's network on the whole split.
    run = json.loads((folder / "run.json").read_text())
    checkpoint = load_checkpoint(folder / "last.pt", expect_config=small_config().model)
    net = checkpoint.model.eval()
    criterion = WeightedBCE(ChannelWeights.from_frequencies(OUTPUT_CHANNELS, tuple(run["loss_weights_from"])))
    with LabelsReader(three_drives.labels) as labels, FlowCacheReader(three_drives.flow) as flow:
        val = [s for s in usable_samples(labels, flow) if s.drive in run["split"]["val"]]
        dataset = FrameDataset(prepare(labels, flow, val, small_config(), NullProgress(), "val"), small_config(), False)
        counter = IoUCounter(2, torch.device("cpu"))
        with torch.no_grad():
            for batch in DataLoader(dataset, batch_size=1):
                logits = net(batch["rgb"], batch["motion"], batch["P"])
                counter.update(logits, batch["target"], criterion(logits, batch["target"]))
    last = checkpoint.record.metrics
    assert counter.iou() == [last["val_moving_iou"], last["val_static_iou"]]
    assert abs(counter.loss() - last["val_loss"]) < 1e-5
