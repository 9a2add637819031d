"""Whole runs on the small fixture: what a run writes, the variants, exact resume, refusals, the non-finite stop."""

from __future__ import annotations

import json
import math

import pytest
import torch
from train_inputs import DRIVES, Inputs, labelled, small_config

from bevmod_core.errors import ConfigError, InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.labels import LabelsReader
from bevmod_core.progress import NullProgress
from bevmod_core.samples import usable_samples
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_model import load_checkpoint
from bevmod_model.model import ResNet18Encoder
from bevmod_train.data import prepare
from bevmod_train.loop import Decision
from bevmod_train.loss import WeightedBCE
from bevmod_train.metrics import IoUCounter
from bevmod_train.run import _drives, load_run_config, train
from bevmod_train.state import load_state

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds


class Recorder:
    """A TrainProgress that keeps what it is told and can interrupt the run when a task starts."""

    def __init__(self, interrupt_at: str | None = None):
        self.interrupt_at, self.started, self.lines, self.statuses = interrupt_at, [], [], []

    def start(self, key, description, total):
        if key == self.interrupt_at:
            raise KeyboardInterrupt
        self.started.append((key, description, total))

    def advance(self, key, steps=1):
        pass

    def log(self, message):
        self.lines.append(message)

    def status(self, key, text):
        self.statuses.append(text)


def run(inputs, out, config, progress=None, resume=False):
    return train(inputs.labels, inputs.flow, out, config, progress, resume)


def test_a_run_writes_checkpoints_metrics_curves_and_its_log(three_drives, tmp_path):
    config, progress = small_config(enet_c=1.3), Recorder()  # ENet weights other than the default
    summary = run(three_drives, tmp_path / "run", config, progress)
    assert summary.status == "completed" and summary.epochs_done == 2
    assert summary.samples == {"train": 10, "val": 5}
    assert summary.split == {"train": list(DRIVES[:2]), "val": [DRIVES[2]]}
    assert [key for key, _, _ in progress.started] == ["prepare training", "prepare validation", "epoch 1", "epoch 2"]
    assert all("samples/s" in text and text.startswith("loss ") for text in progress.statuses)

    folder = tmp_path / "run"
    checkpoint = load_checkpoint(folder / "last.pt", expect_config=config.model)
    record = checkpoint.record
    assert record.epoch == 2 and record.train_config == config.to_dict() and record.variant == config.variant
    assert (record.train_drives, record.val_drives) == (DRIVES[:2], (DRIVES[2],))
    assert 0 < record.threshold < 1 and "validation drives" in record.threshold_chosen_on
    assert record.threshold == record.metrics["val_threshold"]
    best = load_checkpoint(folder / "best.pt", expect_config=config.model)
    assert best.record.epoch == summary.best.epoch
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2] and all(math.isfinite(r["val_loss"]) for r in rows)
    assert (folder / "metrics.csv").read_text().splitlines()[0].startswith("epoch,train_loss,val_loss,val_moving_iou")
    assert (folder / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    record = json.loads((folder / "run.json").read_text())
    assert record["inputs"]["labels"]["artifact_id"] and record["inputs"]["pretrained"] is None
    weights = record["loss_weights"]
    assert 0 < weights["moving"]["positive_fraction"] < weights["static"]["positive_fraction"]
    moving = weights["moving"]
    assert moving["positive_weight"] == pytest.approx(1 / math.log(config.enet_c + moving["positive_fraction"]))
    log = (folder / "log.txt").read_text()
    assert f"loss weights (ENet's 1/ln({config.enet_c:g} + p))" in log
    assert "initialised from scratch" in log and "resampled by majority of area" in log
    assert f"10 training samples (drives {DRIVES[0]}, {DRIVES[1]})" in log
    assert load_run_config(folder) == config


def test_the_log_names_a_long_split_by_its_count_and_ends():
    names = [f"2011_09_26_drive_{n:04d}_sync" for n in range(1, 601)]
    assert _drives(names[:8]) == f"drives {', '.join(names[:8])}"
    assert _drives(names) == f"600 drives, {names[0]} .. {names[-1]} (run.json names them)"


@pytest.mark.parametrize("variant", ["front", "rgb_prev", "rgb", "ipm"])
def test_every_variant_trains(three_drives, tmp_path, variant):
    config = small_config(variant, classes="all" if variant == "front" else "vehicles", epochs=1)
    summary = run(three_drives, tmp_path / "run", config)
    assert summary.status == "completed"
    assert load_checkpoint(tmp_path / "run" / "last.pt").config.head == ("front" if variant == "front" else "bev")


def test_interrupted_and_resumed_run_ends_with_the_weights_of_an_uninterrupted_one(three_drives, tmp_path):
    config = small_config(epochs=3)  # flips and jitter on: the augmentation must replay too
    run(three_drives, tmp_path / "straight", config)
    with pytest.raises(KeyboardInterrupt):
        run(three_drives, tmp_path / "cut", config, Recorder(interrupt_at="epoch 3"))
    assert load_state(tmp_path / "cut" / "state.pt")["epochs_done"] == 2
    summary = run(three_drives, tmp_path / "cut", config.with_changes(workers=1), resume=True)  # workers: speed only
    assert summary.epochs_done == 3

    straight = load_state(tmp_path / "straight" / "state.pt")
    resumed = load_state(tmp_path / "cut" / "state.pt")
    for name, tensor in straight["model"].items():
        assert torch.equal(tensor, resumed["model"][name]), name
    for number, slots in straight["optimizer"]["state"].items():
        for slot in ("exp_avg", "exp_avg_sq", "slow_buffer"):
            assert torch.equal(slots[slot], resumed["optimizer"]["state"][number][slot]), (number, slot)
    assert straight["scheduler"] == resumed["scheduler"]
    timing = {"seconds", "samples_per_s"}
    assert [{k: v for k, v in r.items() if k not in timing} for r in straight["history"]] == [
        {k: v for k, v in r.items() if k not in timing} for r in resumed["history"]
    ]
    assert "resumed" in (tmp_path / "cut" / "log.txt").read_text()


def test_resume_refuses_another_configuration_or_other_inputs(three_drives, kitti_sample, tmp_path):
    config = small_config(epochs=1)
    run(three_drives, tmp_path / "run", config)
    with pytest.raises(ConfigError, match="already holds a run"):
        run(three_drives, tmp_path / "run", config)
    with pytest.raises(ConfigError, match="changed: lr"):
        run(three_drives, tmp_path / "run", config.with_changes(lr=1e-2), resume=True)
    other = labelled(kitti_sample, tmp_path / "other", DRIVES[1:])
    with pytest.raises(StaleArtifactError, match="the run was trained on labels"):
        run(other, tmp_path / "run", config, resume=True)
    with pytest.raises(InputError, match=r"no run\.json"):
        run(three_drives, tmp_path / "nothing", config, resume=True)


def _counter(moving_prob: list[float]) -> IoUCounter:
    """Four cells, the first two moving; ``moving_prob`` the moving channel's probabilities."""
    counter = IoUCounter(2, torch.device("cpu"))
    prob = torch.tensor([moving_prob, [0.5] * 4]).reshape(1, 2, 1, 4)
    target = torch.tensor([[1.0, 1.0, 0.0, 0.0], [0.0] * 4]).reshape(1, 2, 1, 4)
    counter.update(torch.logit(prob), target)
    return counter


def test_the_decision_keeps_flip_averaging_only_where_it_scores_better_on_validation():
    plain, flipped = _counter([0.9, 0.2, 0.6, 0.1]), _counter([0.9, 0.8, 0.1, 0.1])
    decision = Decision.choose(plain, flipped)  # plain: 2/3 at best (0.6 on, or 0.2 off); flipped: all right
    assert (decision.flip_average, decision.moving_iou, decision.flip_moving_iou) == (True, 1.0, 1.0)
    assert 0.1 < decision.threshold <= 0.8 and decision.plain_moving_iou == pytest.approx(2 / 3)
    assert decision.other_threshold == plain.score_histogram(0).best_threshold()[0]
    kept = Decision.choose(flipped, plain)  # flip averaging scoring worse: the plain network, its threshold
    assert (kept.flip_average, kept.moving_iou, kept.other_threshold) == (False, 1.0, decision.other_threshold)
    assert not Decision.choose(plain, plain).flip_average  # a tie keeps the network that does half the work
    alone = Decision.choose(plain, None)
    assert (alone.flip_average, alone.other_threshold, alone.flip_moving_iou) == (False, None, None)


@pytest.mark.parametrize("flip_average", ["auto", "off"])
def test_each_epoch_is_validated_with_and_without_flip_averaging_and_its_checkpoint_keeps_the_better(
    three_drives, tmp_path, flip_average
):
    run(three_drives, tmp_path / "run", small_config(flip_average=flip_average))
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    record = load_checkpoint(tmp_path / "run" / "last.pt").record
    for row in rows:
        plain, flipped = row["val_plain_moving_iou_at_threshold"], row["val_flip_moving_iou_at_threshold"]
        assert plain is not None and 0 <= plain <= 1
        if flip_average == "off":
            assert flipped is None and row["val_other_threshold"] is None and not row["val_flip_average"]
            continue
        assert 0 <= flipped <= 1
        assert row["val_flip_average"] == (flipped > plain)
        assert row["val_moving_iou_at_threshold"] == max(plain, flipped)
    last = rows[-1]
    assert (record.flip_average, record.threshold) == (last["val_flip_average"], last["val_threshold"])
    assert record.threshold_other_flip == last["val_other_threshold"]
    assert record.metrics["val_moving_iou_at_threshold"] == last["val_moving_iou_at_threshold"]


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(three_drives, tmp_path, monkeypatch):
    calls = {"n": 0}
    original = WeightedBCE.forward

    def diverging(self, logits, target, cell_weight=None):
        calls["n"] += 1  # epoch 1: 5 training steps, 3 validation batches; then NaN
        return original(self, logits, target, cell_weight) * (math.nan if calls["n"] > 8 else 1.0)

    monkeypatch.setattr(WeightedBCE, "forward", diverging)
    progress = Recorder()
    summary = run(three_drives, tmp_path / "run", small_config(epochs=3), progress)
    assert summary.status == "stopped: non-finite training loss (nan) at epoch 2 step 1"
    assert summary.epochs_done == 1
    assert any("the last good checkpoint is last.pt (epoch 1)" in line for line in progress.lines)
    assert load_checkpoint(tmp_path / "run" / "last.pt").record.epoch == 1
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 1


def test_imagenet_initialisation_from_a_torchvision_state_dict_file(three_drives, tmp_path):
    torch.manual_seed(7)
    imagenet = ResNet18Encoder(3, 64).state_dict()
    imagenet.update({"fc.weight": torch.zeros(1000, 512), "fc.bias": torch.zeros(1000)})
    weights = tmp_path / "resnet18.pth"
    torch.save(imagenet, weights)
    config = small_config(model={"encoder_width": 64}, pretrained=str(weights), epochs=1, lr=1e-7)
    run(three_drives, tmp_path / "run", config)
    trained = load_checkpoint(tmp_path / "run" / "last.pt").model
    torch.testing.assert_close(trained.rgb_encoder.conv1.weight, imagenet["conv1.weight"], atol=1e-4, rtol=0)
    assert "initialised from ImageNet" in (tmp_path / "run" / "log.txt").read_text()
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert len(record["inputs"]["pretrained"]["sha256"]) == 64


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    """Three synthetic drives with Velodyne scans, labelled with their LiDAR depth."""
    from bevmod_synth import SynthConfig, generate

    folder = tmp_path_factory.mktemp("scanned")
    generate(folder / "kitti", SynthConfig(drives=3, frames=6, image_size=(248, 75), seed=3), workers=1)
    inputs = Inputs(folder / "labels.mcap", folder / "flow.h5")
    label_kitti(folder / "kitti", inputs.labels, workers=1)
    flow_cache(inputs.labels, inputs.flow, FlowConfig(), workers=1)
    return inputs


def test_the_depth_variant_learns_depth_from_the_scans_and_says_so(scanned, tmp_path):
    config = small_config("depth", model={"lift_depth_bins": 24}, epochs=1, precision="bf16")
    summary = run(scanned, tmp_path / "run", config, Recorder())
    assert summary.status == "completed"
    record = load_checkpoint(tmp_path / "run" / "best.pt").record
    assert record.variant == "depth" and "on 10 of 10 training frames" in record.depth_supervision
    log = (tmp_path / "run" / "log.txt").read_text()
    assert "depth: cross-entropy against projected Velodyne returns" in log
    with LabelsReader(scanned.labels) as labels, FlowCacheReader(scanned.flow) as flow:
        prepared = prepare(labels, flow, usable_samples(labels, flow)[:3], config, NullProgress(), "x")
    returns = prepared.depth[prepared.depth > 0].float()
    assert returns.numel() > 100 and returns.min() > 0 and returns.max() < 120  # metres, camera z


def test_the_depth_variant_without_scans_is_one_clear_error(three_drives, tmp_path):
    with pytest.raises(InputError, match="no training frame has a depth map"):
        run(three_drives, tmp_path / "run", small_config("depth", model={"lift_depth_bins": 24}), Recorder())
