"""`bevmod export` and `bevmod predict --runtime` end to end, on the real KITTI drive; skipped without the extras."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_cli.testing import bevmod
from bevmod_core.foxglove import grid_layers
from bevmod_core.grid import BEVGrid
from bevmod_model import ModelConfig, build_model, save_checkpoint

pytestmark = pytest.mark.skipif(
    not all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "onnxruntime")),
    reason="onnx, onnxscript or onnxruntime not installed (pip install 'bevmod-model[onnx]')",
)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """An untrained front-view model (the IPM step stays in the predictor) and its export."""
    folder = tmp_path_factory.mktemp("export")
    config = ModelConfig(head="front", view_transform="none", input_size=(160, 64), grid=BEVGrid(cell=1.0),
                         encoder_width=8, decoder_widths=(8, 8, 8, 8, 8))  # fmt: skip
    checkpoint = save_checkpoint(folder / "model.pt", build_model(config), config)
    result = bevmod("export", str(checkpoint), "--out", str(folder / "model.onnx"))
    return checkpoint, folder / "model.onnx", result


def moving_probabilities(path) -> list[np.ndarray]:
    with open(path, "rb") as f:
        messages = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        return [grid_layers(m)["moving_prob"].copy() for _, channel, _, m in messages if channel.topic.startswith(
            "/bev/predictions/") and not channel.topic.endswith("/image")]  # fmt: skip


def test_export_writes_the_file_and_checks_it_in_onnx_runtime(exported):
    _, onnx_path, result = exported
    assert result.returncode == 0, result.stderr
    assert f"wrote {onnx_path}: inputs rgb, motion, P, output logits, dynamic batch" in result.stdout
    assert "ONNX Runtime matches PyTorch to" in result.stdout
    assert sorted(p.name for p in onnx_path.parent.iterdir()) == ["model.onnx", "model.pt"]  # nothing half-written


def test_predict_in_onnx_runtime_gives_torchs_predictions(exported, kitti_sample, tmp_path):
    checkpoint, onnx_path, _ = exported
    drive = kitti_sample / "2011_09_26" / "2011_09_26_drive_0001_sync"
    torch_run = bevmod("predict", str(checkpoint), str(drive), "--out", str(tmp_path / "torch"), "--precision", "fp32")
    ort_run = bevmod("predict", str(checkpoint), str(drive), "--out", str(tmp_path / "ort"), "--runtime",
                     "onnxruntime", "--onnx", str(onnx_path))  # fmt: skip
    assert torch_run.returncode == 0 and ort_run.returncode == 0, torch_run.stderr + ort_run.stderr
    expected, got = (moving_probabilities(tmp_path / run / "predictions.mcap") for run in ("torch", "ort"))
    assert len(got) == len(expected) == 5
    for a, b in zip(got, expected, strict=True):
        assert np.abs(a.astype(int) - b.astype(int)).max() <= 1  # probabilities x 255, rounded


def test_an_export_of_another_checkpoint_or_a_bad_option_is_one_line(exported, kitti_sample, tmp_path):
    _, onnx_path, _ = exported
    config = ModelConfig(input_size=(160, 64), grid=BEVGrid(cell=1.0), encoder_width=8, decoder_widths=(8,) * 5)
    other = save_checkpoint(tmp_path / "other.pt", build_model(config), config)
    drive = kitti_sample / "2011_09_26" / "2011_09_26_drive_0001_sync"
    for args, message in (
        (("--runtime", "onnxruntime", "--onnx", str(onnx_path)), "this export is not the checkpoint's network"),
        (("--runtime", "tensorrt"), "runtime 'tensorrt' is not one of torch, onnxruntime, openvino"),
        (("--runtime", "onnxruntime", "--precision", "bf16"), "onnxruntime runs the exported network in fp32"),
    ):
        result = bevmod("predict", str(other), str(drive), "--out", str(tmp_path / "out"), *args)
        assert result.returncode == 1
        errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]  # warnings may precede
        assert len(errors) == 1 and message in errors[0], result.stderr
    result = bevmod("export", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "m.onnx"))
    assert result.returncode == 1 and result.stderr.strip().splitlines() == [
        f"error: {tmp_path / 'missing.pt'}: checkpoint does not exist"
    ]
