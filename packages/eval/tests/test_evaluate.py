"""`evaluate` on synthetic drives: every part of the report, opened by readers that did not write it; the refusals."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
from pathlib import Path

import cv2
import matplotlib.image
import numpy as np
import pytest
import torch
from eval_inputs import DRIVES, FAST, QUICK, random_checkpoint, small, with_grid_cell
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.foxglove import grid_layers
from bevmod_core.labels import LabelsReader
from bevmod_core.predictions import TOPIC_LABELS_IMAGE, bev_image_topic, bev_topic, camera_topic
from bevmod_eval import Report, evaluate, read_report, scoring
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_model import Predictor, load_checkpoint
from bevmod_model.runtime import cpu_has_bf16


def strict_json(path: Path) -> dict:
    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def report_dir(synthetic, random_checkpoints, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report")
    table2 = [random_checkpoints[v] for v in ("flow", "rgb_prev", "front")]
    evaluate(table2, synthetic.labels, synthetic.flow, out, FAST)
    return out


def test_report_json_holds_every_part_with_its_meta(report_dir):
    report = strict_json(report_dir / "report.json")
    meta = report["meta"]
    for key in ("checkpoints", "labels", "flow", "grid", "conventions", "device", "versions", "headline"):
        assert meta[key], key
    with LabelsReader(Path(meta["labels"]["path"])) as labels:
        assert meta["labels"]["artifact_id"] == labels.artifact_id
    assert meta["grid"]["cell"] == 0.5 and meta["labels_grid"]["cell"] == 0.25
    assert meta["frames"] == {"evaluated": 22, "drives": list(DRIVES), "selection": meta["frames"]["selection"]}
    assert meta["code"]["version"] and "commit" in meta["code"]
    assert "no checkpoint trained on these labels" in meta["frames"]["selection"]
    assert [row["variant"] for row in report["comparison"]] == [
        "RGB + flow, end-to-end BEV (learned)",
        "RGB + RGB(prev), end-to-end BEV (learned)",
        "RGB + flow, front view + IPM",
    ]
    for row in report["comparison"]:
        assert set(row["fps_model"]) == {"1", "2"} and row["fps_pipeline"] > 0
        result = report["checkpoints"][row["name"]]
        assert list(result["metrics"]["per_range"]) == ["0-10 m", "10-20 m", "20-30 m", "30-40 m", "40-50 m"]
        assert list(result["metrics"]["per_class"]) == ["Car", "Van", "Truck"]
        assert len(result["metrics"]["pr_curves"]["moving"]["precision"]) == 100
        assert result["shown_frames"] and {s["kind"] for s in result["shown_frames"]} <= {"good", "hard"}
        assert row["threshold"] == 0.5 and "default 0.5" in result["threshold_source"]  # none recorded
        scored = [p["precision"] for p in result["precisions"]]  # the scored one (auto) first, fp32 always beside
        assert scored[0] == ("bf16" if cpu_has_bf16() else "fp32") and "fp32" in scored
    front = report["checkpoints"][report["comparison"][2]["name"]]
    assert front["speed"]["pipeline"]["ms_per_frame"]["ipm"] > 0  # the projection is part of its pipeline


def test_report_json_reads_back_into_the_same_types(report_dir):
    report = read_report(report_dir / "report.json")
    assert isinstance(report, Report) and report.comparison[0].name == "random-flow"
    assert Report.from_json(report.to_json()) == report


def test_report_md_links_only_files_that_exist_and_the_pngs_open(report_dir):
    markdown = (report_dir / "report.md").read_text()
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)
    assert len(linked) == 5  # per range, PR curves, three qualitative grids
    named = re.findall(r"`([\w/.-]+\.(?:png|json|mcap))`", markdown)
    for name in {*linked, *named}:
        assert (report_dir / name).is_file(), name
    assert "54.5" in markdown and "mIoU" in markdown
    for png in (report_dir / "figures").iterdir():
        assert cv2.imread(str(png)) is not None
        assert matplotlib.image.imread(png).ndim == 3


def test_predictions_mcap_decodes_and_lies_on_the_labels_timestamps(report_dir, synthetic):
    report = strict_json(report_dir / "report.json")
    flow_name, prev_name, front_name = (row["name"] for row in report["comparison"])
    with open(report_dir / "predictions.mcap", "rb") as f:
        messages = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    by_topic: dict[str, list] = {}
    for _, channel, message, decoded in messages:
        by_topic.setdefault(channel.topic, []).append((channel.metadata["drive"], message.log_time, decoded))
    per_checkpoint = {
        topic(name) for name in (flow_name, prev_name, front_name) for topic in (bev_topic, bev_image_topic)
    }
    assert set(by_topic) == {TOPIC_LABELS_IMAGE, camera_topic(front_name), *per_checkpoint}
    with LabelsReader(synthetic.labels) as labels:
        stamps = {(k.drive, k.timestamp_ns) for k in labels.frames if k.frame > 0}
    for entries in by_topic.values():
        assert {(drive, t) for drive, t, _ in entries} == stamps
    _, _, grid = by_topic[bev_topic(flow_name)][0]
    layers = grid_layers(grid)
    assert layers["moving"].shape == (100, 100) and set(np.unique(layers["moving"])) <= {0, 1}
    # drawn where the labels' grid is, so that the two overlay in Foxglove's 3D panel
    with open(synthetic.labels, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        _, _, _, labels_grid = next(reader.iter_decoded_messages(topics=["/bev/labels"]))

    def pose(g):
        p, q = g.pose.position, g.pose.orientation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]

    assert grid.frame_id == labels_grid.frame_id
    np.testing.assert_allclose(pose(grid), pose(labels_grid), atol=1e-9)


def test_an_oracle_scores_full_marks(synthetic, random_checkpoints, tmp_path, monkeypatch):
    """Predicting the truth itself must give IoU 1 everywhere: frames, grids and classes line up.

    The oracle's truth is read here from the labels without eval's code: the vehicles' class-layer values and a
    2 x 2 majority from the labels' 0.25 m cells to the model's 0.5 m ones.
    """
    vehicles = [1, 2, 3]  # Car, Van, Truck: 1 + their index in KITTI's object types
    getitem, batch = scoring.EvalFrames.__getitem__, Predictor.batch

    def with_truth(self, number):
        item = getitem(self, number)
        labels, _ = self.readers()
        s = self.samples[number]
        bev = labels.bev(s.drive, s.frame)
        layers = [bev.moving & np.isin(bev.class_id, vehicles), bev.static & np.isin(bev.class_id, vehicles)]
        coarse = [layer.reshape(100, 2, 100, 2).mean(axis=(1, 3)) >= 0.5 for layer in layers]
        item["truth"] = torch.from_numpy(np.stack(coarse).astype(np.float32))
        return item

    def oracle(self, inputs):
        return (inputs["truth"], None) if "truth" in inputs else batch(self, inputs)

    monkeypatch.setattr(scoring.EvalFrames, "__getitem__", with_truth)
    monkeypatch.setattr(Predictor, "batch", oracle)
    report = evaluate([random_checkpoints["flow"]], synthetic.labels, synthetic.flow, tmp_path, QUICK)
    metrics = next(iter(report.checkpoints.values())).metrics
    overall = metrics.overall
    assert overall.moving_iou == overall.static_iou == overall.moving_precision == 1.0
    assert overall.frame_mean_moving_iou == 1.0
    assert all(s.moving_iou in (1.0, None) for s in metrics.per_range.values())
    assert metrics.pr_curves["moving"].average_precision == 1.0
    assert not (tmp_path / "predictions.mcap").exists()


def test_a_training_run_is_scored_on_its_validation_drives_at_its_threshold(synthetic, trained_run, tmp_path):
    report = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path, QUICK)
    assert report.meta.frames.drives == [DRIVES[1]]
    assert report.meta.frames.selection == "the checkpoints' validation drives"
    assert report.meta.checkpoints[0]["record"]["epoch"] == 1
    (row,) = report.comparison
    result = report.checkpoints[row.name]
    assert row.threshold == result.threshold == 0.4 and "chosen on the validation drive" in result.threshold_source
    assert row.moving_iou == result.metrics.overall.moving_iou  # decided at 0.4 ...
    assert row.moving_iou_at_half == result.metrics.iou_at("moving", 0.5)  # ... and shown at 0.5 beside it
    every_drive = dataclasses.replace(QUICK, drives="*", threshold=0.3)
    named = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "all", every_drive)
    result = next(iter(named.checkpoints.values()))
    assert result.notes == [f"evaluated on drives it was trained on: {DRIVES[0]}"]
    assert result.threshold == 0.3 and result.threshold_source == "--threshold 0.3"


def test_the_same_frames_at_another_precision_are_scored_beside(synthetic, trained_run, tmp_path):
    config = dataclasses.replace(QUICK, precision="fp32", compare_precisions=("fp32", "bf16"))
    result = next(
        iter(evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path, config).checkpoints.values())
    )
    fp32, bf16 = result.precisions
    assert (fp32.precision, bf16.precision) == ("fp32", "bf16")
    assert fp32.moving_iou == result.metrics.overall.moving_iou and fp32.max_probability_difference == 0
    assert 0 < bf16.max_probability_difference < 0.1  # bfloat16 keeps 8 bits of mantissa: close, not equal


def _moving_iou(report: Report) -> float | None:
    (result,) = report.checkpoints.values()
    return result.metrics.overall.moving_iou


def test_flip_averaging_is_what_is_scored_beside_the_plain_network_and_the_report_says_so(
    synthetic, trained_run, tmp_path
):
    config = dataclasses.replace(QUICK, precision="fp32", compare_precisions=("fp32",))
    plain = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "plain", config)
    forced = dataclasses.replace(config, flip_average=True)
    flipped = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "flipped", forced)
    (p,), (f,) = plain.checkpoints.values(), flipped.checkpoints.values()
    assert "flip averaged (--flip-average)" in " ".join(f.notes) and not any("flip" in n for n in p.notes)
    assert flipped.meta.eval_config["flip_average"] is True and plain.meta.eval_config["flip_average"] is None
    # other scores: the network's probabilities are averaged with its mirror's (the same network run twice is not)
    assert f.metrics.pr_curves["moving"].average_precision != p.metrics.pr_curves["moving"].average_precision
    assert [(s.flip_average, s.threshold) for s in p.precisions] == [(False, 0.4)]
    scored, without = f.precisions  # the flip-averaged network, then the same frames without flip averaging
    assert (scored.flip_average, without.flip_average, without.threshold) == (True, False, 0.4)
    assert without.moving_iou == p.metrics.overall.moving_iou and without.static_iou == p.metrics.overall.static_iou
    assert without.max_probability_difference > 0
    assert "| flip averaged |" in (tmp_path / "flipped" / "report.md").read_text()


def test_a_checkpoint_that_chose_flip_averaging_is_scored_so_at_the_threshold_chosen_for_it(
    synthetic, trained_run, tmp_path
):
    """The record's choice (made by training on its validation drives) is the default; each setting decides at its
    own threshold, and --no-flip-average (flip_average=False) scores the plain network at the plain one."""
    checkpoint = load_checkpoint(trained_run)
    metrics = {"val_plain_moving_iou_at_threshold": 0.2, "val_flip_moving_iou_at_threshold": 0.25}
    record = dataclasses.replace(
        checkpoint.record, flip_average=True, threshold=0.45, threshold_other_flip=0.4, metrics=metrics
    )
    chose = random_checkpoint(tmp_path / "chose" / "best.pt", small("flow"), seed=1, record=record)
    config = dataclasses.replace(QUICK, precision="fp32", compare_precisions=("fp32",))
    default = evaluate([chose], synthetic.labels, synthetic.flow, tmp_path / "default", config)
    (result,) = default.checkpoints.values()
    assert result.threshold == 0.45
    assert "flip averaged (the checkpoint's choice: validation moving IoU 25.0 % with it, 20.0 % without" in " ".join(
        result.notes
    )
    forced = dataclasses.replace(config, flip_average=True, threshold=0.45)
    assert _moving_iou(evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "f", forced)) == (
        result.metrics.overall.moving_iou
    )  # the same weights flip-averaged at 0.45
    no_flip = evaluate(
        [chose], synthetic.labels, synthetic.flow, tmp_path / "no", dataclasses.replace(config, flip_average=False)
    )
    (plain,) = no_flip.checkpoints.values()
    assert plain.threshold == 0.4 and not any("flip" in n for n in plain.notes)
    assert plain.metrics.overall.moving_iou == _moving_iou(
        evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "p", config)
    )
    assert result.precisions[1].moving_iou == plain.metrics.overall.moving_iou  # the row without it, at 0.4


@pytest.mark.skipif(
    not all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "openvino", "nncf")),
    reason="openvino or nncf not installed (pip install 'bevmod-eval[int8]')",
)
def test_int8_is_calibrated_on_training_drives_and_scored_beside_fp32(synthetic, trained_run, random_checkpoints,
                                                                       tmp_path, monkeypatch):  # fmt: skip
    calibrated_on = []
    frames = scoring.EvalFrames.__init__

    def record(self, labels, flow, samples, config):
        calibrated_on.append({s.drive for s in samples})
        frames(self, labels, flow, samples, config)

    monkeypatch.setattr(scoring.EvalFrames, "__init__", record)
    config = dataclasses.replace(QUICK, runtime="openvino", precision="int8", compare_precisions=("fp32",))
    report = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path, config)
    assert calibrated_on[0] == {DRIVES[0]}  # its training drive; scored on the validation drive
    result = next(iter(report.checkpoints.values()))
    int8, fp32 = result.precisions
    assert (int8.precision, int8.runtime, fp32.precision, fp32.runtime) == ("int8", "openvino", "fp32", "torch")
    assert result.speed.precision == "int8" and result.speed.runtime == "openvino"
    assert 0 < fp32.max_probability_difference < 0.2
    assert "| int8 | openvino |" in (tmp_path / "report.md").read_text()
    with pytest.raises(ConfigError, match="calibrates on frames of the checkpoint's training drives"):
        evaluate([random_checkpoints["flow"]], synthetic.labels, synthetic.flow, tmp_path / "random", config)


def test_int8_outside_openvino_is_refused():
    with pytest.raises(ConfigError, match="int8 runs in OpenVINO only"):
        dataclasses.replace(QUICK, precision="int8")


def test_eval_needs_no_train_package():
    """`pip install packages/core packages/model packages/flow packages/eval` evaluates: nox's eval session has no train."""
    from importlib.metadata import requires

    assert not [r for r in requires("bevmod-eval") or [] if r.startswith("bevmod-train")]
    if os.environ.get("BEVMOD_ISOLATED_ENV") != "1":
        pytest.skip("the environment holds every package; nox runs this in eval's own environment")
    assert importlib.util.find_spec("bevmod_train") is None


def test_flow_of_other_settings_than_training_is_refused(synthetic, trained_run, tmp_path):
    other_flow = tmp_path / "flow_half.h5"
    flow_cache(synthetic.labels, other_flow, FlowConfig(scale=0.5), workers=1)
    with pytest.raises(StaleArtifactError, match="trained on flow cache"):
        evaluate([trained_run], synthetic.labels, other_flow, tmp_path / "report", QUICK)


def test_flow_of_other_labels_is_refused(synthetic, random_checkpoints, tmp_path):
    one_drive = tmp_path / "labels_one.mcap"
    label_kitti(synthetic.kitti, one_drive, pattern="*_0001_sync", workers=1)
    with pytest.raises(StaleArtifactError, match="computed from labels") as caught:
        evaluate([random_checkpoints["flow"]], one_drive, synthetic.flow, tmp_path / "report", QUICK)
    assert "\n" not in str(caught.value)


def test_checkpoints_on_different_grids_and_unknown_drives_are_refused(synthetic, random_checkpoints, tmp_path):
    model = small("flow")
    coarse = random_checkpoint(tmp_path / "coarse.pt", with_grid_cell(model, 1.0))
    with pytest.raises(ConfigError, match="different BEV grids"):
        evaluate([random_checkpoints["flow"], coarse], synthetic.labels, synthetic.flow, tmp_path / "r", QUICK)
    with pytest.raises(ConfigError, match="matches no drive"):
        evaluate([coarse], synthetic.labels, synthetic.flow, tmp_path / "r", dataclasses.replace(QUICK, drives="x*"))
    finer = random_checkpoint(tmp_path / "fine.pt", with_grid_cell(model, 0.2))
    with pytest.raises(ConfigError, match="grid the labels cannot be scored on"):
        evaluate([finer], synthetic.labels, synthetic.flow, tmp_path / "r", QUICK)
    assert not (tmp_path / "r" / "report.json").exists()  # no report before the inputs are checked


def test_two_checkpoints_of_one_name_get_distinct_names(synthetic, random_checkpoints, tmp_path):
    config = dataclasses.replace(QUICK, drives="*_0002_sync")
    twice = [random_checkpoints["flow"], random_checkpoints["flow"]]
    names = [row.name for row in evaluate(twice, synthetic.labels, synthetic.flow, tmp_path, config).comparison]
    assert names == ["random-flow", "random-flow-2"]
