import pytest
import torch

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_model import __version__, build_model, load_checkpoint, save_checkpoint
from bevmod_model.checkpoint import FORMAT

from .helpers import inputs, light_config


def test_a_checkpoint_gives_back_the_same_network_and_extra(tmp_path):
    config = light_config(view_transform="lift", motion="rgb_prev")
    model = build_model(config).eval()
    path = save_checkpoint(tmp_path / "best.pt", model, config, {"epoch": 7, "metrics": {"miou": 0.5}})
    assert [p.name for p in tmp_path.iterdir()] == ["best.pt"]  # no temporary file left beside it
    loaded = load_checkpoint(path, expect_config=config)
    assert loaded.config == config
    assert loaded.extra == {"epoch": 7, "metrics": {"miou": 0.5}}
    assert loaded.bevmod_version == __version__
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
