"""`--runtime auto` (`choose_runtime`): which runtime and precision run on which hardware, and the export cache."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_model import Checkpoint, Predictor, TrainingRecord, build_model
from bevmod_model import runtime as runtime_module
from bevmod_model import runtimes as runtimes_module
from bevmod_model.config import VIEW_TRANSFORMS
from bevmod_model.runtimes import INT8, RUNTIMES, cached_export, choose_runtime, export_cache

from .helpers import inputs, light_config

CPU = torch.device("cpu")
HAS_OPENVINO = all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "openvino"))
needs_openvino = pytest.mark.skipif(not HAS_OPENVINO, reason="openvino not installed (bevmod-model[openvino])")


def config_of(view: str):
    return light_config(head="front" if view == "none" else "bev", view_transform=view, lift_depth_bins=4)


@pytest.fixture
def bf16_native(monkeypatch):
    """Make this CPU one that computes bf16 natively (AMX or AVX512-BF16), or not."""

    def set_to(native: bool) -> None:
        monkeypatch.setattr(runtime_module, "cpu_has_bf16", lambda: native)

    return set_to


@pytest.fixture
def without_openvino(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "openvino" else real(name, *a))


@needs_openvino
@pytest.mark.parametrize("precision", ["auto", "fp32"])
def test_fp32_on_a_cpu_without_bf16_runs_in_openvino(bf16_native, precision):
    bf16_native(False)
    for view in VIEW_TRANSFORMS:
        choice = choose_runtime("auto", precision, CPU, config_of(view))
        assert (choice.runtime, choice.precision) == ("openvino", "fp32")
        assert choice.why.startswith("auto: ") and "f32" in choice.why


def test_without_openvino_auto_is_torch_fp32_and_says_which_extra_would_be_faster(bf16_native, without_openvino):
    bf16_native(False)
    choice = choose_runtime("auto", "auto", CPU, config_of("lift"))
    assert (choice.runtime, choice.precision) == ("torch", "fp32")
    assert "not installed" in choice.why and "bevmod-model[openvino]" in choice.why


def test_a_cpu_with_bf16_keeps_torch_bf16_whose_geometry_stays_float32(bf16_native):
    bf16_native(True)
    for view in VIEW_TRANSFORMS:
        choice = choose_runtime("auto", "auto", CPU, config_of(view))
        assert (choice.runtime, choice.precision) == ("torch", "bf16")
        assert "native" in choice.why


def test_auto_never_takes_a_path_that_changes_the_decisions(bf16_native):
    """int8 moves decisions, OpenVINO's bf16 computes the geometry in bf16: auto takes neither unless asked for."""
    for native in (False, True):
        bf16_native(native)
        for view in VIEW_TRANSFORMS:
            for precision in ("auto", "fp32", "bf16"):
                choice = choose_runtime("auto", precision, CPU, config_of(view))
                assert choice.precision != INT8
                assert (choice.runtime, choice.precision) != ("openvino", "bf16")


def test_int8_runs_in_openvino_and_an_explicit_runtime_is_taken_as_asked(bf16_native):
    bf16_native(False)
    assert choose_runtime("auto", "int8", CPU).runtime == "openvino"
    for runtime in RUNTIMES:
        choice = choose_runtime(runtime, "fp32", CPU, config_of("learned"))
        assert (choice.runtime, choice.precision, choice.why) == (runtime, "fp32", f"--runtime {runtime}")
    with pytest.raises(ConfigError, match="int8 runs in OpenVINO only"):
        choose_runtime("torch", "int8", CPU)


def test_cuda_runs_in_torch():
    choice = choose_runtime("auto", "fp32", torch.device("cuda"), config_of("learned"))
    assert (choice.runtime, choice.precision) == ("torch", "fp32") and "cuda" in choice.why


def checkpoint_of(view: str, seed: int = 0) -> Checkpoint:
    config = config_of(view)
    torch.manual_seed(seed)
    return Checkpoint(build_model(config).eval(), config, TrainingRecord(threshold=0.45), "test")


@pytest.mark.slow
@needs_openvino
def test_the_predictor_runs_what_auto_chose_with_torchs_probabilities(bf16_native, tmp_path, monkeypatch):
    monkeypatch.setenv("BEVMOD_CACHE", str(tmp_path))
    bf16_native(False)
    checkpoint = checkpoint_of("lift")
    rgb, motion, P = inputs(checkpoint.config, batch=2)
    batch = {"rgb": rgb, "motion": motion, "P": P}
    auto = Predictor(checkpoint, "cpu", "auto", runtime="auto")
    assert (auto.runtime, auto.precision) == ("openvino", "fp32")
    assert auto.runtime_choice.runtime == "openvino" and auto.runtime_choice.why
    expected = Predictor(checkpoint_of("lift"), "cpu", "fp32", runtime="torch").network(batch)
    assert (auto.network(batch) - expected).abs().max() < 1e-4


@pytest.mark.slow
@needs_openvino
def test_a_checkpoint_is_exported_once_into_the_cache_and_a_foreign_file_there_is_made_anew(tmp_path, monkeypatch):
    monkeypatch.setenv("BEVMOD_CACHE", str(tmp_path))
    exports = []
    real = runtimes_module.export_onnx

    def counted(checkpoint, out, *args, **kwargs):
        exports.append(out)
        return real(checkpoint, out, *args, **kwargs)

    monkeypatch.setattr(runtimes_module, "export_onnx", counted)
    checkpoint = checkpoint_of("learned")
    Predictor(checkpoint, "cpu", "fp32", runtime="openvino")
    Predictor(checkpoint_of("learned"), "cpu", "fp32", runtime="openvino")  # the same weights: the same file
    assert len(exports) == 1 and exports[0].parent == export_cache() == tmp_path / "exports"
    exports[0].write_bytes(b"not an ONNX file")  # cut short, say
    Predictor(checkpoint, "cpu", "fp32", runtime="openvino")
    other = checkpoint_of("learned", seed=1)
    Predictor(other, "cpu", "fp32", runtime="openvino")  # other weights: another file
    assert len(exports) == 3 and exports[1] == exports[0] and exports[2] != exports[0]


def test_an_empty_bevmod_cache_turns_the_cache_off(monkeypatch):
    monkeypatch.setenv("BEVMOD_CACHE", "")
    assert export_cache() is None
    assert cached_export(checkpoint_of("learned")) is None  # the caller exports to a temporary file
    monkeypatch.delenv("BEVMOD_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere")
    assert export_cache() == Path("/somewhere/bevmod/exports")
