"""`bevmod eval` end to end: synthetic drives, labels, flow (the commands), a `tiny` run and a front-view run, the report.

Every file of the report is opened by a reader that did not write it: JSON
by the standard library, PNG by OpenCV and matplotlib, predictions.mcap by
the `mcap` reader decoding every message with its protobuf schema, and the
Markdown's links resolved against the folder.
"""

from __future__ import annotations

import json
import re

import cv2
import matplotlib.image
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_cli.testing import bevmod, bevmod_ok
from bevmod_train.config import preset
from bevmod_train.run import train

pytestmark = pytest.mark.slow  # trains models, runs whole stages or kills processes: minutes, not seconds


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two synthetic drives, labelled, with flow; a `tiny` BEV run and a `tiny` front-view run, one epoch each."""
    folder = tmp_path_factory.mktemp("eval_cli")
    kitti, labels, flow = folder / "kitti", folder / "labels.mcap", folder / "flow.h5"
    bevmod_ok("synth", str(kitti), "--drives", "2", "--frames", "12", "--size", "414x125", "--no-velodyne")
    bevmod_ok("label", str(kitti), "--out", str(labels), "--workers", "1")
    bevmod_ok("flow", str(labels), "--out", str(flow), "--workers", "1")
    # Trained through the library (the train stage's own command is tested in test_train_cli.py).
    for name, variant, classes in (("tiny", "flow", "vehicles"), ("front", "front", "all")):
        config = preset(
            "tiny", variant, epochs=1, batch_size=4, workers=0, classes=classes, val_drives=("*_0002_sync",)
        )
        train(labels, flow, folder / name, config)
    return folder


def test_eval_of_a_tiny_run_and_a_front_view_run_writes_a_report_others_can_open(runs):
    report_dir = runs / "report"
    result = bevmod_ok(
        "eval",
        str(runs / "tiny" / "best.pt"),
        str(runs / "front" / "best.pt"),
        "--labels",
        str(runs / "labels.mcap"),
        "--flow",
        str(runs / "flow.h5"),
        "--out",
        str(report_dir),
        "--speed-iterations",
        "1",
    )
    assert result.stdout.startswith(f"wrote {report_dir / 'report.md'}: 11 frames of 2011_09_26_drive_0002_sync")
    assert "tiny-best (RGB + flow, end-to-end BEV (learned)): mIoU" in result.stdout
    assert "front-best (RGB + flow, front view + IPM): mIoU" in result.stdout

    report = json.loads((report_dir / "report.json").read_text())
    assert [row["name"] for row in report["comparison"]] == ["tiny-best", "front-best"]
    assert report["meta"]["checkpoints"][0]["record"]["preset"] == "tiny"
    notes = report["checkpoints"]["front-best"]["notes"]
    assert notes == ["trained on classes 'all', scored on 'vehicles'"]

    markdown = (report_dir / "report.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown)
    assert len(images) == 4
    for name in {*images, *re.findall(r"`([\w/.-]+\.(?:png|json|mcap))`", markdown)}:
        assert (report_dir / name).is_file(), name
    for png in images:
        assert cv2.imread(str(report_dir / png)) is not None and matplotlib.image.imread(report_dir / png).ndim == 3

    with open(report_dir / "predictions.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [d for _, _, _, d in reader.iter_decoded_messages()]
    # 11 frames: the labels image, each checkpoint's grid and image, and the front view's image-plane prediction
    assert len(decoded) == 11 * (1 + 2 + 2 + 1) and all(d.ByteSize() > 0 for d in decoded)


def test_eval_refuses_labels_its_flow_cache_was_not_made_from(runs, tmp_path):
    other = tmp_path / "one_drive.mcap"
    bevmod_ok("label", str(runs / "kitti"), "--out", str(other), "--drives", "*_0001_sync", "--workers", "1")
    result = bevmod(
        "eval",
        str(runs / "tiny" / "best.pt"),
        "--labels",
        str(other),
        "--flow",
        str(runs / "flow.h5"),
        "--out",
        str(tmp_path / "report"),
    )
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "flow cache was computed from labels" in errors[0]
    assert not (tmp_path / "report").exists()
