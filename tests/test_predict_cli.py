"""`bevmod predict` on the real KITTI drive (raw, no labels needed) and `bevmod demo`'s refusals, end to end."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_cli.testing import bevmod, bevmod_ok
from bevmod_core.grid import BEVGrid
from bevmod_model import ModelConfig, build_model, save_checkpoint


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """An untrained flow model: predict's plumbing does not depend on what the weights learned."""
    config = ModelConfig(input_size=(256, 80), grid=BEVGrid(cell=0.5), encoder_width=16,
                         decoder_widths=(32, 32, 16, 16, 8))  # fmt: skip
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "model.pt", build_model(config), config)


def test_predict_on_the_real_kitti_drive(checkpoint, kitti_sample, tmp_path):
    drive = kitti_sample / "2011_09_26" / "2011_09_26_drive_0001_sync"
    result = bevmod_ok("predict", str(checkpoint), str(drive), "--out", str(tmp_path), "--threshold", "0.3")
    assert "5 frames of 1 drive(s)" in result.stdout and "1 first frames without a predecessor" in result.stdout
    records = [json.loads(line) for line in (tmp_path / "objects.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in records] == [1, 2, 3, 4, 5]  # the drive's images are frames 0-5
    assert all(r["velocity_frame"] == "camera_02, ego motion removed" for r in records)
    stamps = (drive / "image_02" / "timestamps.txt").read_text().split("\n")
    assert records[0]["timestamp_ns"] % 1_000_000_000 == int(stamps[1].split(".")[1])
    with open(tmp_path / "predictions.mcap", "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len({m.log_time for _, _, m, _ in decoded}) == 5


def test_predict_bad_input_is_one_line(checkpoint, tmp_path):
    result = bevmod("predict", str(checkpoint), str(tmp_path / "nowhere"), "--out", str(tmp_path / "out"))
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"error: {tmp_path / 'nowhere'}: does not exist (expected a KITTI raw root or drive folder, or a labels MCAP)"
    ]
    not_a_checkpoint = tmp_path / "x.pt"
    not_a_checkpoint.write_bytes(b"garbage")
    result = bevmod("predict", str(not_a_checkpoint), str(tmp_path), "--out", str(tmp_path / "out"))
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


def test_demo_refuses_a_folder_that_is_not_its_own(tmp_path):
    (tmp_path / "thesis.tex").write_text("mine")
    result = bevmod("demo", str(tmp_path))
    assert result.returncode == 1
    assert "not a bevmod chain folder" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert (tmp_path / "thesis.tex").read_text() == "mine" and len(list(tmp_path.iterdir())) == 1


def test_reproduce_refuses_a_negative_number_of_training_jobs_before_it_writes(tmp_path):
    result = bevmod("reproduce", str(tmp_path / "study"), "--train-jobs", "-1")
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == ["error: train_jobs must be >= 0 (0: one per CPU core), got -1"]
    assert not (tmp_path / "study").exists()
