"""`evaluate` on synthetic drives: every part of the report, opened by readers that did not write it; the refusals."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import cv2
import matplotlib.image
import numpy as np
import pytest
from eval_inputs import DRIVES, FAST, QUICK, random_checkpoint, small
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.foxglove import grid_layers
from bevmod_core.labels import LabelsReader
from bevmod_eval import evaluate, evaluation
from bevmod_eval.predictions import TOPIC_LABELS_IMAGE, bev_image_topic, bev_topic, camera_topic
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_train.config import preset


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
    front = report["checkpoints"][report["comparison"][2]["name"]]
    assert front["speed"]["pipeline"]["ms_per_frame"]["ipm"] > 0  # the projection is part of its pipeline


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
    """Predicting the training target itself must give IoU 1 everywhere: frames, grids and classes line up."""

    network = evaluation.forward  # still times the network for the speed section, where there is no target

    def oracle(item, batch, device):
        return batch["target"].to(device) if "target" in batch else network(item, batch, device)

    monkeypatch.setattr(evaluation, "forward", oracle)
    report = evaluate([random_checkpoints["flow"]], synthetic.labels, synthetic.flow, tmp_path, QUICK)
    metrics = next(iter(report["checkpoints"].values()))["metrics"]
    overall = metrics["overall"]
    assert overall["moving_iou"] == overall["static_iou"] == overall["moving_precision"] == 1.0
    assert overall["frame_mean_moving_iou"] == 1.0
    assert all(s["moving_iou"] in (1.0, None) for s in metrics["per_range"].values())
    assert metrics["pr_curves"]["moving"]["average_precision"] == 1.0
    assert not (tmp_path / "predictions.mcap").exists()


def test_a_training_run_is_scored_on_its_validation_drives(synthetic, trained_run, tmp_path):
    report = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path, QUICK)
    assert report["meta"]["frames"]["drives"] == [DRIVES[1]]
    assert report["meta"]["frames"]["selection"] == "the checkpoints' validation drives"
    assert report["meta"]["checkpoints"][0]["train"]["epoch"] == 1
    every_drive = dataclasses.replace(QUICK, drives="*")
    named = evaluate([trained_run], synthetic.labels, synthetic.flow, tmp_path / "all", every_drive)
    notes = next(iter(named["checkpoints"].values()))["notes"]
    assert notes == [f"evaluated on drives it was trained on: {DRIVES[0]}"]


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
    model = small(preset("tiny", "flow").model)
    coarse = random_checkpoint(
        tmp_path / "coarse.pt", dataclasses.replace(model, grid=dataclasses.replace(model.grid, cell=1.0))
    )
    with pytest.raises(ConfigError, match="different BEV grids"):
        evaluate([random_checkpoints["flow"], coarse], synthetic.labels, synthetic.flow, tmp_path / "r", QUICK)
    with pytest.raises(ConfigError, match="matches no drive"):
        evaluate([coarse], synthetic.labels, synthetic.flow, tmp_path / "r", dataclasses.replace(QUICK, drives="x*"))
    finer = random_checkpoint(
        tmp_path / "fine.pt", dataclasses.replace(model, grid=dataclasses.replace(model.grid, cell=0.2))
    )
    with pytest.raises(ConfigError, match="grid the labels cannot be scored on"):
        evaluate([finer], synthetic.labels, synthetic.flow, tmp_path / "r", QUICK)
    assert not (tmp_path / "r").exists()  # nothing written before the inputs are checked


def test_two_checkpoints_of_one_name_get_distinct_names(synthetic, random_checkpoints, tmp_path):
    config = dataclasses.replace(QUICK, drives="*_0002_sync")
    twice = [random_checkpoints["flow"], random_checkpoints["flow"]]
    names = [row["name"] for row in evaluate(twice, synthetic.labels, synthetic.flow, tmp_path, config)["comparison"]]
    assert names == ["random-flow", "random-flow-2"]
