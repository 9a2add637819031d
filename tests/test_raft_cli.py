"""`bevmod flow --backend raft` on a labels MCAP (sharded, resumed), and eval and predict following the cache's weights.

Needs the authors' small RAFT weights (../shared/flow-weights/raft-small.pth); skipped with the reason without them.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from bevmod_cli.testing import bevmod
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid
from bevmod_label import label_kitti
from bevmod_model import ModelConfig, build_model, save_checkpoint
from bevmod_model.record import ArtifactRef, TrainingRecord
from bevmod_synth import SynthConfig, generate

WEIGHTS = Path(__file__).resolve().parents[2] / "shared" / "flow-weights" / "raft-small.pth"
SHA256 = "c7d41b9cc88442bb8aa911dbb33086dac55a226394b142937ff22d5578717332"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def raft_cache(tmp_path_factory):
    """Labels of two synthetic drives of 4 frames at 310x94 and their RAFT cache, made in two shards and a merge,
    with the weights in a folder of their own (the tests move them)."""
    if not WEIGHTS.is_file():
        pytest.skip(f"the authors' small RAFT weights are not at {WEIGHTS} (see ../shared/flow-weights/README.md)")
    folder = tmp_path_factory.mktemp("raft")
    generate(folder / "kitti", SynthConfig(drives=2, frames=4, image_size=(310, 94), write_velodyne=False))
    label_kitti(folder / "kitti", folder / "labels.mcap")
    weights = folder / "weights" / "raft-small.pth"
    weights.parent.mkdir()
    shutil.copy(WEIGHTS, weights)
    labels, out = folder / "labels.mcap", folder / "flow.h5"
    raft = ("--backend", "raft", "--weights", str(weights), "--iterations", "4", "--device", "cpu")
    first = bevmod("flow", str(labels), "--out", str(out), *raft, "--shard", "1/2", "--workers", "1")
    assert first.returncode == 0 and first.stdout.startswith("shard 1/2: 3 frames of 1 drive"), first.stderr
    # The unsharded run resumes: it computes the other shard's frames only, with two worker processes.
    rest = bevmod("flow", str(labels), "--out", str(out), *raft, "--workers", "2")
    assert rest.returncode == 0 and "6 frames of 2 drives (3 computed, 3 from earlier runs" in rest.stdout, rest.stderr
    assert "raft small at scale 1" in rest.stdout
    return folder, labels, out, weights


def test_a_sharded_and_resumed_raft_cache_is_the_one_made_in_one_run(raft_cache, tmp_path):
    _, labels, out, weights = raft_cache
    whole = tmp_path / "whole.h5"
    args = ("--backend", "raft", "--weights", str(weights), "--iterations", "4", "--device", "cpu", "--workers", "1")
    assert bevmod("flow", str(labels), "--out", str(whole), *args).returncode == 0
    with FlowCacheReader(out) as a, FlowCacheReader(whole) as b:
        assert a.artifact_id == b.artifact_id and a.frames() == b.frames() and len(a.frames()) == 6
        assert a.config["params"]["weights_sha256"] == SHA256
        for key in a.frames():
            # One torch thread in a worker process, two in this one: the sums may round differently.
            np.testing.assert_allclose(a.flow(*key), b.flow(*key), atol=0.02)
    rerun = bevmod("flow", str(labels), "--out", str(out), *args)
    assert rerun.returncode == 0 and "is up to date" in rerun.stdout


def test_other_weights_are_refused_for_this_cache_in_one_line(raft_cache, tmp_path):
    _, labels, out, _ = raft_cache
    truncated = tmp_path / "raft-small.pth"
    truncated.write_bytes(WEIGHTS.read_bytes()[:100_000])
    result = bevmod("flow", str(labels), "--out", str(out), "--backend", "raft", "--weights", str(truncated))
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1
    assert f"{truncated}: cannot be read as a PyTorch file" in result.stderr and "Traceback" not in result.stderr


def _checkpoint(folder: Path, labels: Path, flow: Path) -> Path:
    """An untrained flow model whose record names this cache, as `bevmod train` writes it: eval and predict
    compute flow at inference with the settings the record names, whatever the weights learned."""
    config = ModelConfig(input_size=(256, 80), grid=BEVGrid(cell=0.5), encoder_width=16,
                         decoder_widths=(32, 32, 16, 16, 8))  # fmt: skip
    with FlowCacheReader(flow) as cache:
        record = TrainingRecord(variant="flow", labels=ArtifactRef(str(labels), _labels_id(labels)),
                                flow=ArtifactRef(str(flow), cache.artifact_id), flow_settings=dict(cache.config),
                                train_drives=(cache.drives()[0],), val_drives=(cache.drives()[1],))  # fmt: skip
    return save_checkpoint(folder / "model.pt", build_model(config), config, record)


def _labels_id(labels: Path) -> str:
    from bevmod_core.labels import LabelsReader

    with LabelsReader(labels) as reader:
        return reader.artifact_id


def test_predict_and_eval_compute_flow_with_the_weights_the_cache_names(raft_cache, tmp_path):
    _, labels, flow, weights = raft_cache
    checkpoint = _checkpoint(tmp_path, labels, flow)
    moved = tmp_path / "elsewhere" / "raft-small.pth"
    moved.parent.mkdir()
    shutil.move(weights, moved)
    try:
        gone = [
            bevmod("predict", str(checkpoint), str(labels), "--out", str(tmp_path / "p")),
            bevmod("eval", str(checkpoint), "--labels", str(labels), "--flow", str(flow), "--out", str(tmp_path / "e")),
        ]
        for result in gone:
            assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1, result.stderr
            assert f"{weights}: flow weights file does not exist" in result.stderr and SHA256 in result.stderr
            assert "--flow-weights FILE" in result.stderr
        wrong = tmp_path / "other.pth"
        wrong.write_bytes(moved.read_bytes())
        with open(wrong, "ab") as f:
            f.write(b"\0")  # another digest; torch reads it as the same state dict
        result = bevmod("predict", str(checkpoint), str(labels), "--out", str(tmp_path / "p"), "--flow-weights",
                        str(wrong))  # fmt: skip
        assert result.returncode == 1 and f"but the flow cache was computed with {SHA256}" in result.stderr
        result = bevmod("predict", str(checkpoint), str(labels), "--out", str(tmp_path / "p"), "--device", "cpu",
                        "--flow-weights", str(moved))  # fmt: skip
        assert result.returncode == 0 and "6 frames of 2 drive(s)" in result.stdout, result.stderr
    finally:
        shutil.move(moved, weights)
