"""run.json carries a checksum of itself: a value changed on disk is one line, not a run continued from it."""

from __future__ import annotations

import json

import pytest

from bevmod_core.errors import DamagedArtifactError
from bevmod_core.verify import verify
from bevmod_train.folder import RUN_FORMAT, read_run, run_json

RUN = {
    "format": RUN_FORMAT,
    "config": {"epochs": 3},
    "inputs": {"labels": {"artifact_id": "ab"}},
    "samples": {"train": 9},
}


def test_run_json_reads_back_what_was_written(tmp_path):
    (tmp_path / "run.json").write_text(run_json(RUN))
    assert read_run(tmp_path) == RUN


def test_a_changed_value_is_refused_in_one_line_and_found_by_verify(tmp_path):
    (tmp_path / "run.json").write_text(run_json(RUN).replace('"train": 9', '"train": 8'))
    with pytest.raises(DamagedArtifactError, match=r"run\.json does not match the checksum recorded"):
        read_run(tmp_path)
    (found,) = verify(tmp_path / "run.json")
    assert found.damage == ["does not match the checksum recorded when it was written"]


def test_a_run_json_of_an_earlier_version_without_a_checksum_is_read(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps(RUN))
    assert read_run(tmp_path) == RUN
