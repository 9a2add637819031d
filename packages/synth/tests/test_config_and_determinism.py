"""The same seed writes the same bytes; bad options are one-line errors; a drive made otherwise is not overwritten."""

from __future__ import annotations

import json

import pytest

from bevmod_core.errors import ConfigError, InputError
from bevmod_synth import SynthConfig, generate, parse_size

TINY = SynthConfig(drives=1, frames=3, seed=3, image_size=(96, 32), write_flow=True)


def test_the_same_seed_writes_the_same_bytes(tmp_path, digest):
    generate(tmp_path / "a", TINY)
    generate(tmp_path / "b", TINY)
    a, b = digest(tmp_path / "a"), digest(tmp_path / "b")
    assert len(a) > 10 and a == b
    generate(tmp_path / "c", SynthConfig(drives=1, frames=3, seed=4, image_size=(96, 32), write_flow=True))
    c = digest(tmp_path / "c")
    assert a.keys() == c.keys() and a != c


def test_provenance_is_in_the_sidecar(tmp_path):
    generate(tmp_path, TINY)
    truth = json.loads(next(tmp_path.rglob("ground_truth.json")).read_text())
    provenance = truth["provenance"]
    assert provenance["stage"] == "synth" and provenance["config"] == TINY.to_dict() == truth["config"]
    assert "bevmod-synth" in provenance["versions"] and len(provenance["artifact_id"]) == 32
    assert truth["seed"] == 3 and truth["format"] == "bevmod.synth.ground_truth/1"


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"drives": 0}, "drives"),
        ({"frames": 1}, "frames"),
        ({"seed": -1}, "seed"),
        ({"image_size": (8, 8)}, "image size"),
        ({"annotation_noise": -0.5}, "annotation noise"),
        ({"first_drive": 9999, "drives": 2}, "drive numbers"),
    ],
)
def test_bad_options_are_one_line_config_errors(options, words):
    with pytest.raises(ConfigError) as error:
        SynthConfig(**options)
    assert words in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize("text", ["621", "621x", "x188", "621*188", "big"])
def test_bad_sizes(text):
    with pytest.raises(ConfigError, match="WIDTHxHEIGHT"):
        parse_size(text)


def test_sizes():
    assert parse_size("621x188") == (621, 188) and parse_size(" 310X94 ") == (310, 94)


def test_an_existing_drive_is_kept_if_made_alike_and_refused_if_not_unless_overwrite(tmp_path):
    config = SynthConfig(drives=1, frames=2, image_size=(32, 16), write_velodyne=False)
    generate(tmp_path, config)
    again = generate(tmp_path, config)
    assert [d.kept for d in again.drives] == [True] and again.drives[0].frames == 2
    other = SynthConfig(drives=1, frames=3, image_size=(32, 16), write_velodyne=False)
    with pytest.raises(InputError, match="already exists") as error:
        generate(tmp_path, other)
    assert "another configuration (frames 2 -> 3)" in str(error.value) and "--overwrite" in str(error.value)
    assert "\n" not in str(error.value)
    summary = generate(tmp_path, other, overwrite=True)
    assert summary.drives[0].frames == 3 and not summary.drives[0].kept
