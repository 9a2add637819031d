import pytest
import torch

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_model import __version__, build_model, load_checkpoint, save_checkpoint
from bevmod_model.checkpoint import FORMAT, FORMAT_V1
from bevmod_model.record import ArtifactRef, TrainingRecord

from .helpers import inputs, light_config

RECORD = TrainingRecord(
    variant="rgb_prev",
    preset="tiny",
    classes=("Car", "Van", "Truck"),
    labels=ArtifactRef("labels.mcap", "a" * 32),
    flow=ArtifactRef("flow.h5", "b" * 32),
    flow_settings={"backend": "dis", "params": {"preset": "tuned"}, "scale": 1.0},
    train_drives=("d1",),
    val_drives=("d2",),
    threshold=0.35,
    threshold_chosen_on="validation drives d2",
    epoch=7,
    metrics={"val_moving_iou": 0.5},
)


def test_a_checkpoint_gives_back_the_same_network_and_record(tmp_path):
    config = light_config(view_transform="lift", motion="rgb_prev")
    model = build_model(config).eval()
    path = save_checkpoint(tmp_path / "best.pt", model, config, RECORD)
    assert [p.name for p in tmp_path.iterdir()] == ["best.pt"]  # no temporary file left beside it
    loaded = load_checkpoint(path, expect_config=config)
    assert loaded.config == config
    assert loaded.record == RECORD and loaded.record.threshold == 0.35
    assert loaded.bevmod_version == __version__ and loaded.converted_from is None
    batch = inputs(config)
    with torch.no_grad():
        assert torch.equal(loaded.model.eval()(*batch), model(*batch))


def test_a_checkpoint_for_another_configuration_is_refused_naming_the_difference(tmp_path):
    config = light_config()
    path = save_checkpoint(tmp_path / "c.pt", build_model(config), config)
    with pytest.raises(StaleArtifactError, match=r"view_transform: 'learned' != 'ipm'"):
        load_checkpoint(path, expect_config=light_config(view_transform="ipm"))


def test_weights_that_do_not_fit_their_configuration_are_refused(tmp_path):
    config = light_config()
    path = save_checkpoint(tmp_path / "c.pt", build_model(config), config)
    payload = torch.load(path, weights_only=True)
    del payload["state_dict"]["decoder.stages.0.conv.weight"]
    torch.save(payload, path)
    with pytest.raises(StaleArtifactError, match="do not fit"):
        load_checkpoint(path)


def test_a_configuration_this_version_does_not_know_is_refused(tmp_path):
    config = light_config()
    path = save_checkpoint(tmp_path / "c.pt", build_model(config), config)
    payload = torch.load(path, weights_only=True)
    payload["model_config"]["attention_heads"] = 8
    torch.save(payload, path)
    with pytest.raises(StaleArtifactError, match="unknown model configuration keys"):
        load_checkpoint(path)


def test_files_that_are_not_checkpoints_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_checkpoint(tmp_path / "absent.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00" * 64)
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(garbage)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(InputError, match=f"expected '{FORMAT}'"):
        load_checkpoint(other)


def test_saving_with_a_configuration_the_model_was_not_built_from_is_a_bug(tmp_path):
    with pytest.raises(ValueError, match="head"):
        save_checkpoint(
            tmp_path / "c.pt", build_model(light_config()), light_config(head="front", view_transform="none")
        )


def test_a_format_1_checkpoint_is_converted_to_the_typed_record(tmp_path):
    """bevmod 0.1 wrote a free-form ``extra`` dict; it reads as a TrainingRecord, flow settings from the cache."""
    from bevmod_core.flowcache import FlowCacheWriter, flow_provenance

    provenance = flow_provenance("dis", {"preset": "tuned", "finest_scale": 1}, 0.5, "a" * 32)
    cache = tmp_path / "flow.h5"
    with FlowCacheWriter(cache, provenance):
        pass
    config = light_config()
    path = save_checkpoint(tmp_path / "old.pt", build_model(config), config)
    payload = torch.load(path, weights_only=True)
    del payload["record"]
    payload["format"] = FORMAT_V1
    payload["extra"] = {
        "train_config": {"variant": "flow", "preset": "tiny", "classes": "vehicles"},
        "inputs": {
            "labels": {"path": "labels.mcap", "artifact_id": "a" * 32},
            "flow": {"path": str(cache), "artifact_id": provenance["artifact_id"]},
            "pretrained": None,
        },
        "split": {"train": ["d1", "d3"], "val": ["d2"]},
        "epoch": 3,
        "metrics": {"val_moving_iou": 0.2},
        "best": {"epoch": 3, "val_moving_iou": 0.2},
    }
    torch.save(payload, path)
    loaded = load_checkpoint(path)
    record = loaded.record
    assert loaded.converted_from == FORMAT_V1
    assert (record.variant, record.preset, record.classes) == ("flow", "tiny", ("Car", "Van", "Truck"))
    assert record.labels == ArtifactRef("labels.mcap", "a" * 32) and record.trained_on("a" * 32)
    assert record.flow_settings == {**provenance["config"]}
    assert (record.train_drives, record.val_drives, record.epoch, record.threshold) == (("d1", "d3"), ("d2",), 3, 0.5)
    cache.unlink()  # gone: the settings are unknown, not guessed
    assert load_checkpoint(path).record.flow_settings is None


def test_a_damaged_record_is_refused_in_one_line(tmp_path):
    config = light_config()
    path = save_checkpoint(tmp_path / "c.pt", build_model(config), config, RECORD)
    payload = torch.load(path, weights_only=True)
    payload["record"]["threshold"] = 1.5
    torch.save(payload, path)
    with pytest.raises(StaleArtifactError, match="training record"):
        load_checkpoint(path)
