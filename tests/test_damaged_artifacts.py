"""No damaged byte changes a result silently: each artifact with one byte changed, at offsets spread over the whole
file, one offset at a time, read as the stages read it.

Every read either ends in a `BevmodError` (one line naming the file: exit 1 from the command) or gives exactly
what the undamaged file gives (a byte nothing reads, such as padding). The labels MCAP and the flow cache are read
whole through the readers every stage uses (`LabelsReader`, `FlowCacheReader`: every message and field of every
frame, and their metadata); a checkpoint through `load_checkpoint` (config, record, every weight); a predictions
MCAP, which no stage reads, through `bevmod_core.verify`, which must call it damaged.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from bevmod_core.errors import BevmodError, DamagedArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid
from bevmod_core.labels import LabelsReader
from bevmod_core.verify import verify_file
from bevmod_eval import EvalConfig, evaluate
from bevmod_flow import FlowConfig, flow_cache
from bevmod_label import label_kitti
from bevmod_model import ModelConfig, build_model, load_checkpoint, save_checkpoint
from bevmod_synth import SynthConfig, generate

pytestmark = pytest.mark.slow  # the session's artifacts are made by synth, label, flow and eval
OFFSETS = 160  # per artifact, spread evenly over the file, and the last bytes (footers, summaries) densely


@pytest.fixture(scope="session")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two synthetic drives of 6 small frames, labelled, their flow, a small random network and its predictions."""
    folder = tmp_path_factory.mktemp("damage")
    generate(folder / "kitti", SynthConfig(drives=2, frames=6, image_size=(124, 38)), workers=1)
    label_kitti(folder / "kitti", folder / "labels.mcap", workers=1)
    flow_cache(folder / "labels.mcap", folder / "flow.h5", FlowConfig(), workers=1)
    config = ModelConfig(input_size=(64, 32), grid=BEVGrid(cell=2.0), encoder_width=8, decoder_widths=(16, 8, 8, 8, 8))
    torch.manual_seed(0)
    checkpoint = save_checkpoint(folder / "model.pt", build_model(config), config)
    quick = EvalConfig(speed_batch_sizes=(1,), speed_warmup=0, speed_iterations=1, pipeline_frames=1,
                       compare_precisions=("fp32",), shown_hard=0, shown_good=0)  # fmt: skip
    evaluate([checkpoint], folder / "labels.mcap", folder / "flow.h5", folder / "report", quick)
    return {
        "labels": folder / "labels.mcap",
        "flow": folder / "flow.h5",
        "checkpoint": checkpoint,
        "predictions": folder / "report" / "predictions.mcap",
    }


def read_labels(path: Path) -> list[Any]:
    """Everything a stage takes from a labels MCAP."""
    seen: list[Any] = []
    with LabelsReader(path) as labels:
        seen += [labels.dataset, labels.artifact_id, labels.grid, labels.frames]
        seen += [(labels.camera(d).P.tobytes(), labels.camera(d).width, labels.camera(d).height) for d in labels.drives]
        for key in labels.frames:
            drive, frame = key.drive, key.frame
            bev = labels.bev(drive, frame)
            seen += [labels.record(drive, frame), bev.moving.tobytes(), bev.static.tobytes(), bev.class_id.tobytes()]
            seen += [labels.front_view(drive, frame).tobytes(), labels.T_world_camera(drive, frame).tobytes()]
            seen.append(labels.image(drive, frame).tobytes() if key.has_image else None)
            seen.append(labels.depth(drive, frame).tobytes() if labels.has_depth(drive, frame) else None)
    return seen


def read_flow(path: Path) -> list[Any]:
    """Everything a stage takes from a flow cache."""
    with FlowCacheReader(path) as cache:
        seen: list[Any] = [cache.provenance, cache.artifact_id, cache.labels_artifact_id, cache.scale, cache.frames()]
        seen += [(cache.field_size(d), cache.image_size(d)) for d in cache.drives()]
        seen += [cache.flow(d, f).tobytes() for d, f in cache.frames()]
    return seen


def read_checkpoint(path: Path) -> list[Any]:
    """What evaluation and prediction take from a checkpoint: the network's configuration, record and weights."""
    checkpoint = load_checkpoint(path)
    weights = [(name, t.numpy().tobytes()) for name, t in checkpoint.model.state_dict().items()]
    return [checkpoint.config, checkpoint.record, checkpoint.bevmod_version, *weights]


def read_predictions(path: Path) -> list[Any]:
    """A predictions MCAP read whole by `bevmod info --verify`, its first damage raised."""
    result = verify_file(path)
    if result.damage:
        raise DamagedArtifactError(result.damage[0], path)
    return [result.kind, result.checked]


def offsets(size: int) -> list[int]:
    spread = np.linspace(0, size - 1, OFFSETS).astype(int)
    return sorted({*spread.tolist(), *range(max(0, size - 120), size, 3)})


def damage_outcomes(path: Path, read: Callable[[Path], list[Any]], tmp_path: Path) -> dict[str, list[int]]:
    """Offset by offset: 'error' (one-line BevmodError), 'same' (the undamaged result), else 'silent'."""
    intact = read(path)
    data = path.read_bytes()
    damaged = tmp_path / f"damaged{path.suffix}"
    outcomes: dict[str, list[int]] = {"error": [], "same": [], "silent": []}
    for offset in offsets(len(data)):
        copy = bytearray(data)
        copy[offset] ^= 0xFF
        damaged.write_bytes(copy)
        try:
            result = read(damaged)
        except BevmodError as exc:
            line = exc.one_line()
            assert "\n" not in line and str(damaged) in line, (offset, line)
            outcomes["error"].append(offset)
            continue
        outcomes["same" if _equal(result, intact) else "silent"].append(offset)
    return outcomes


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


@pytest.mark.parametrize(
    ("kind", "read"),
    [("labels", read_labels), ("flow", read_flow), ("checkpoint", read_checkpoint)],
)
def test_a_damaged_byte_is_an_error_or_changes_nothing(artifacts, tmp_path, kind, read):
    outcomes = damage_outcomes(artifacts[kind], read, tmp_path)
    assert not outcomes["silent"], f"{kind}: read as intact with other contents at offsets {outcomes['silent'][:10]}"
    # Nearly every byte is read and checked: the offsets that change nothing are padding and unread bytes.
    assert len(outcomes["error"]) > 0.8 * sum(map(len, outcomes.values())), outcomes["same"]


def test_every_damaged_byte_of_a_predictions_mcap_is_found(artifacts, tmp_path):
    outcomes = damage_outcomes(artifacts["predictions"], read_predictions, tmp_path)
    # Every byte of an MCAP is its magic or lies under a CRC (a chunk's, the data section's, the summary's).
    assert not outcomes["same"] and not outcomes["silent"], outcomes


def _damaged_copy(source: Path, target: Path, offset: int) -> Path:
    data = bytearray(source.read_bytes())
    data[offset] ^= 0xFF
    target.write_bytes(data)
    return target


def test_info_verify_names_each_damaged_chunk_and_exits_1(artifacts, tmp_path, bevmod_here):
    code, out, _ = bevmod_here("info", "--verify", str(artifacts["labels"].parent))
    assert code == 0 and "0 of 7 artifacts damaged" in out, out  # 2 ground truths, labels, flow, model, report
    with LabelsReader(artifacts["labels"]) as labels:
        chunks = [(place.start, place.length) for place in labels._chunks]
    damaged = artifacts["labels"].read_bytes()
    copy = bytearray(damaged)
    for start, length in chunks[:2]:
        copy[start + length // 2] ^= 0xFF  # inside the compressed records of the first two chunks
    (tmp_path / "labels.mcap").write_bytes(copy)
    code, out, _ = bevmod_here("info", "--verify", str(tmp_path / "labels.mcap"))
    lines = [line for line in out.splitlines() if line.startswith("damaged")]
    assert code == 1 and len(lines) == 2, out
    for number, (line, (start, length)) in enumerate(zip(lines, chunks, strict=False)):
        assert f"chunk {number} (bytes {start}-{start + length})" in line, line


def test_a_damaged_flow_field_found_by_a_dataloader_worker_is_one_line(artifacts, tmp_path, bevmod_here):
    with FlowCacheReader(artifacts["flow"]) as cache:
        drive, frame = cache.frames()[2]
        offset = cache._flow[drive].id.get_chunk_info(cache._rows[(drive, frame)]).byte_offset + 10
    flow = _damaged_copy(artifacts["flow"], tmp_path / "flow.h5", offset)
    code, _, err = bevmod_here(
        "train", str(artifacts["labels"]), str(flow), "--out", str(tmp_path / "run"), "--preset", "tiny",
        "--epochs", "1", "--batch-size", "2", "--val-drives", "*_0002_sync", "--workers", "1",
    )  # fmt: skip
    expected = f"error: {flow}: damaged flow field of drive {drive} frame {frame}: its bytes do not match"
    assert code == 1 and err.strip().splitlines()[-1].startswith(expected), err
    assert "Traceback" not in err and "DataLoader worker" not in err, err
