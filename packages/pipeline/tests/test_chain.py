"""The chain on a few tiny synthetic drives, continued and refused as promised; predictions on its outputs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.foxglove import grid_layers
from bevmod_core.labels import LabelsReader
from bevmod_core.predictions import bev_topic
from bevmod_core.workers import usable_cpus
from bevmod_eval import EvalConfig, evaluate
from bevmod_model import load_checkpoint
from bevmod_pipeline import ChainConfig, predict, run_chain
from bevmod_pipeline.chain import TEST_SEED_OFFSET, _train_plan

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds

# The two runs train side by side (in worker processes, whatever the machine has), each on its share of the cores.
TINY = ChainConfig(drives=3, val_drives=1, test_drives=1, frames=8, image_size=(248, 75), epochs=1, batch_size=4,
                   workers=1, train_jobs=2, speed_iterations=1)  # fmt: skip


class _Lines:
    """A Progress that keeps its lines and its bars' names."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.bars: dict[str, str] = {}

    def start(self, key: str, description: str, total: int | None) -> None:
        self.bars[key] = description

    def advance(self, key: str, steps: int = 1) -> None:
        pass

    def log(self, message: str) -> None:
        self.lines.append(message)


@pytest.fixture(scope="module")
def shown():
    return _Lines()


@pytest.fixture(scope="module")
def chain(tmp_path_factory, shown):
    return run_chain(tmp_path_factory.mktemp("chain") / "out", TINY, shown)


def test_every_artifact_is_there(chain):
    out = chain.out_dir
    for name in ("chain.json", "INDEX.md", "labels.mcap", "flow.h5", "report/report.md", "report/report.json",
                 "report/predictions.mcap", "runs/depth/best.pt", "runs/front/best.pt", "split.json"):  # fmt: skip
        assert (out / name).is_file(), name
    assert len(list((out / "kitti" / "2011_09_26").glob("*_sync"))) == 4
    assert [row.name for row in chain.report.comparison] == ["depth-best", "front-best"]
    # Trained on 0001-0002, chosen on 0003, scored on 0004 alone: a drive of another seed.
    assert chain.report.meta.frames.drives == ["2011_09_26_drive_0004_sync"]
    assert json.loads((out / "split.json").read_text()) == {
        "train": ["2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"],
        "val": ["2011_09_26_drive_0003_sync"],
    }
    test_truth = json.loads(
        (out / "kitti" / "2011_09_26" / "2011_09_26_drive_0004_sync" / "ground_truth.json").read_text()
    )
    assert test_truth["seed"] == TINY.seed + TEST_SEED_OFFSET
    index = (out / "INDEX.md").read_text()
    assert "runs/front/" in index and "Foxglove" in index
    assert "Training drives: 2 drives, `2011_09_26_drive_0001_sync` to `2011_09_26_drive_0002_sync`." in index
    assert "Validation drives (best epoch, decision threshold, flip averaging): `2011_09_26_drive_0003_sync`." in index


def test_the_runs_trained_side_by_side_each_named_in_its_lines_and_bars(chain, shown):
    threads = max(1, usable_cpus() // 2)
    assert f"training depth, front side by side, each on {threads} of the {usable_cpus()} CPU cores" in shown.lines
    for variant in ("depth", "front"):
        assert any(line.startswith(f"{variant}: epoch 1/1: train loss") for line in shown.lines), variant
        assert shown.bars[f"{variant}/epoch 1"] == f"{variant}: epoch 1/1"
        log = (chain.runs[variant] / "log.txt").read_text()
        assert "epoch 1/1: train loss" in log and f"{variant}: epoch" not in log  # the run's own log, as it wrote it
        # its share of the cores for the whole run, whatever the other does: recorded with the run
        precision = json.loads((chain.runs[variant] / "run.json").read_text())["precision"]  # what auto chose here
        assert f"on cpu in {precision} ({threads} threads;" in log
        assert load_checkpoint(chain.runs[variant] / "best.pt").record.train_config["threads"] == threads
    assert [line.split(": ")[0] for line in chain.steps[3:5]] == ["train depth", "train front"]


@pytest.mark.parametrize(
    ("variants", "train_jobs", "cpus", "plan"),
    [
        (("depth", "lift", "flow", "rgb_prev", "front"), 2, 2, [([0, 1, 2, 3], 2, 1), ([4], 1, 2)]),  # reproduction
        (("depth", "front"), 0, 2, [([0, 1], 2, 1)]),  # one per core
        (("depth", "front"), 0, 8, [([0, 1], 2, 4)]),  # at most one per run
        (("depth", "lift", "flow"), 2, 5, [([0, 1], 2, 2), ([2], 1, 5)]),
        (("depth", "lift", "flow"), 3, 2, [([0, 1, 2], 3, 1)]),  # more runs than cores: a thread each
        (("depth", "front"), 1, 2, [([0, 1], 1, 0)]),  # one at a time, on the trainer's default threads
    ],
)
def test_the_plan_fixes_each_runs_threads_and_trains_the_runs_left_over_on_more(variants, train_jobs, cpus, plan):
    config = dataclasses.replace(TINY, variants=variants, train_jobs=train_jobs, device="cpu")
    assert _train_plan(config, cpus) == plan


def test_a_rerun_continues_and_keeps_what_is_done(chain):
    before = {p: p.stat().st_mtime_ns for p in (chain.labels, chain.runs["depth"] / "best.pt")}
    # with other settings of speed alone, which the folder does not hold against it
    again = run_chain(chain.out_dir, dataclasses.replace(TINY, workers=2, train_jobs=1))
    assert again.steps[0].startswith("synth: kept") and again.steps[1].startswith("label: kept")
    assert "0 fields computed" in again.steps[2]
    assert {p: p.stat().st_mtime_ns for p in before} == before


def test_another_configuration_is_refused(chain):
    with pytest.raises(StaleArtifactError, match="changed: frames"):
        run_chain(chain.out_dir, ChainConfig(**{**TINY.to_dict(), "frames": 9}))


def test_a_foreign_folder_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(StaleArtifactError, match="not a bevmod chain folder"):
        run_chain(tmp_path, TINY)


def _objects(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_predict_on_a_raw_drive(chain, tmp_path):
    drive = chain.out_dir / "kitti" / "2011_09_26" / "2011_09_26_drive_0003_sync"
    summary = predict(chain.runs["depth"] / "best.pt", drive, tmp_path)
    assert summary.frames == TINY.frames - 1 and summary.skipped == 1  # frame 0 has no predecessor
    records = _objects(tmp_path / "objects.jsonl")
    assert [r["frame"] for r in records] == list(range(1, TINY.frames))
    assert all(r["velocity_frame"] == "camera_02, ego motion removed" for r in records)
    with open(tmp_path / "predictions.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = {channel.topic for _, channel, _, _ in reader.iter_decoded_messages()}
    assert topics and all(t.startswith("/") for t in topics)


def test_predict_on_a_labels_mcap_with_a_front_view_checkpoint(chain, tmp_path):
    summary = predict(chain.runs["front"] / "best.pt", chain.labels, tmp_path, drives="*_0003_*")
    assert summary.drives == 1 and summary.frames == TINY.frames - 1
    with LabelsReader(chain.labels) as labels:
        stamps = {k.frame: k.timestamp_ns for k in labels.frames if k.drive.endswith("0003_sync")}
    assert {r["frame"]: r["timestamp_ns"] for r in _objects(tmp_path / "objects.jsonl")} == {
        f: stamps[f] for f in range(1, TINY.frames)
    }
    with open(tmp_path / "predictions.mcap", "rb") as f:
        topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    assert any("label" in t for t in topics)  # ground truth beside the predictions


def test_predict_refuses_what_it_cannot_read(chain, tmp_path):
    with pytest.raises(InputError):
        predict(chain.runs["depth"] / "best.pt", tmp_path / "nowhere", tmp_path / "out")
    assert not (tmp_path / "out" / "predictions.mcap").exists()


def _moving_probabilities(path: Path, topic: str) -> dict[tuple[str, int], np.ndarray]:
    """(drive, log time) -> the moving-probability layer (x 255) of each Grid on ``topic``."""
    found = {}
    with open(path, "rb") as f:
        for _, channel, message, grid in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=[topic]
        ):
            found[(channel.metadata["drive"], message.log_time)] = grid_layers(grid)["moving_prob"]
    return found


def test_eval_predict_and_the_demo_table_agree_on_the_same_frames(chain, tmp_path):
    """One prediction path: the report's predictions (whose decisions make the demo's table and the figures) and
    `bevmod predict`'s on the same held-out frames are the same numbers; predict computes the flow afresh."""
    held_out = chain.report.meta.frames.drives
    for variant in ("depth", "front"):
        out = tmp_path / variant
        predict(chain.runs[variant] / "best.pt", chain.labels, out, drives=held_out[0])
        name = f"{variant}-best"
        from_eval = _moving_probabilities(chain.out_dir / "report" / "predictions.mcap", bev_topic(name))
        from_predict = _moving_probabilities(out / "predictions.mcap", bev_topic("prediction"))
        assert from_eval.keys() == from_predict.keys() and len(from_eval) == chain.report.meta.frames.evaluated
        for key, layer in from_eval.items():
            assert np.abs(layer.astype(int) - from_predict[key].astype(int)).max() <= 1, (variant, key)
        # and the table decides at the threshold the checkpoint carries, as predict does
        row = next(r for r in chain.report.comparison if r.name == name)
        assert row.threshold == load_checkpoint(chain.runs[variant] / "best.pt").record.threshold


def test_flip_averaged_predictions_of_eval_and_predict_agree_and_differ_from_plain_ones(chain, tmp_path):
    drive = chain.report.meta.frames.drives[0]
    checkpoint = chain.runs["depth"] / "best.pt"
    found = {}
    for flip in (True, False):  # forced either way, whatever the checkpoint chose
        config = EvalConfig(
            drives=(drive,), flip_average=flip, speed_batch_sizes=(1,), speed_iterations=1, pipeline_frames=1
        )
        evaluate([checkpoint], chain.labels, chain.flow, tmp_path / f"report-{flip}", config)
        predict(checkpoint, chain.labels, tmp_path / f"predict-{flip}", drives=drive, flip_average=flip)
        from_eval = _moving_probabilities(tmp_path / f"report-{flip}" / "predictions.mcap", bev_topic("depth-best"))
        from_predict = _moving_probabilities(tmp_path / f"predict-{flip}" / "predictions.mcap", bev_topic("prediction"))
        assert from_eval.keys() == from_predict.keys() and from_eval
        for key, layer in from_eval.items():
            assert np.abs(layer.astype(int) - from_predict[key].astype(int)).max() <= 1, key
        found[flip] = from_eval
    assert any(
        np.abs(layer.astype(int) - found[False][key].astype(int)).max() > 1 for key, layer in found[True].items()
    )
