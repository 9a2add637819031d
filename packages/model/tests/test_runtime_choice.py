"""`--runtime auto` (`choose_runtime`, `fastest_fp32`): which runtime and precision run on which hardware, the
timing of the fp32 runtimes and its cache, and the export cache."""

from __future__ import annotations

import importlib.util
import json
import types
from pathlib import Path

import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_model import Checkpoint, Predictor, TrainingRecord, build_model
from bevmod_model import runtime as runtime_module
from bevmod_model import runtimes as runtimes_module
from bevmod_model.config import VIEW_TRANSFORMS
from bevmod_model.runtimes import (
    AUTO,
    INT8,
    RUNTIMES,
    cached_export,
    choose_runtime,
    export_cache,
    fastest_fp32,
    installed_runtimes,
    runtime_cache,
    seconds_per_call,
)

from .helpers import inputs, light_config

CPU = torch.device("cpu")
HAS_OPENVINO = all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "openvino"))
needs_openvino = pytest.mark.skipif(not HAS_OPENVINO, reason="openvino not installed (bevmod-model[openvino])")
HAS_BOTH = HAS_OPENVINO and importlib.util.find_spec("onnxruntime") is not None
needs_both = pytest.mark.skipif(not HAS_BOTH, reason="needs onnxruntime and openvino (bevmod-model[onnx,openvino])")


def config_of(view: str):
    return light_config(head="front" if view == "none" else "bev", view_transform=view, lift_depth_bins=4)


@pytest.fixture
def bf16_native(monkeypatch):
    """Make this CPU one that computes bf16 natively (AMX or AVX512-BF16), or not."""

    def set_to(native: bool) -> None:
        monkeypatch.setattr(runtime_module, "cpu_has_bf16", lambda: native)

    return set_to


@pytest.fixture
def without_exported_runtimes(monkeypatch):
    real = importlib.util.find_spec
    hidden = ("openvino", "onnxruntime")
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in hidden else real(name, *a))


@needs_openvino
@pytest.mark.parametrize("precision", ["auto", "fp32"])
def test_fp32_on_a_cpu_without_bf16_is_timed_among_the_installed_runtimes(bf16_native, precision):
    bf16_native(False)
    assert installed_runtimes()[0] == "torch" and "openvino" in installed_runtimes()
    for view in VIEW_TRANSFORMS:
        choice = choose_runtime("auto", precision, CPU, config_of(view))
        assert (choice.runtime, choice.precision) == (AUTO, "fp32")  # `Predictor` times them (`fastest_fp32`)
        assert choice.why.startswith("auto: ") and all(r in choice.why for r in installed_runtimes())


def test_without_exported_runtimes_auto_is_torch_fp32_and_says_which_extra_would_be_faster(
    bf16_native, without_exported_runtimes
):
    bf16_native(False)
    assert installed_runtimes() == ("torch",)
    choice = choose_runtime("auto", "auto", CPU, config_of("lift"))
    assert (choice.runtime, choice.precision) == ("torch", "fp32")
    assert "installed" in choice.why and "bevmod-model[openvino]" in choice.why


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
def test_the_predictor_runs_the_runtime_it_timed_fastest_with_torchs_probabilities(bf16_native, tmp_path, monkeypatch):
    monkeypatch.setenv("BEVMOD_CACHE", str(tmp_path))
    bf16_native(False)
    checkpoint = checkpoint_of("lift")
    rgb, motion, P = inputs(checkpoint.config, batch=2)
    batch = {"rgb": rgb, "motion": motion, "P": P}
    auto = Predictor(checkpoint, "cpu", "auto", runtime="auto", batch_size=2)
    assert auto.runtime in installed_runtimes() and auto.precision == "fp32"
    timed = auto.runtime_choice.why
    assert "at batch 2" in timed and all(r in timed for r in installed_runtimes())
    fps = {r: float(timed.split(f"{r} ")[-1].split(",")[0]) for r in installed_runtimes()}
    assert max(fps, key=fps.__getitem__) == auto.runtime  # the fastest of those it timed
    expected = Predictor(checkpoint_of("lift"), "cpu", "fp32", runtime="torch").network(batch)
    assert (auto.network(batch) - expected).abs().max() < 1e-4


def test_the_timer_takes_each_runtime_in_turns_and_keeps_its_best_steady_call(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(runtimes_module, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    ran: list[str] = []

    def runtime(name: str, seconds: float, after_another: float = 0.0):
        def call() -> None:
            # The first call after another runtime's pays for that runtime's threads, still spinning.
            clock[0] += seconds + (after_another if ran and ran[-1] != name else 0.0)
            ran.append(name)

        return call

    # "slow" is over the budget per call: one call a block, which counts.
    short, slow = runtime("short", 2**-6, after_another=2**-4), runtime("slow", 2**-1)  # binary: exact sums
    best = seconds_per_call({"short": short, "slow": slow}, rounds=3, budget_s=2**-3)
    assert best == {"short": 2**-6, "slow": 2**-1}
    blocks = [name for i, name in enumerate(ran) if i == 0 or ran[i - 1] != name]
    assert blocks == ["short", "slow"] * 4  # one warm-up call each, then three rounds in turns
    assert ran.count("slow") == 4 and ran.count("short") == 1 + 3 * (1 + 8)  # 8 steady calls fill the budget


@pytest.fixture
def timings(monkeypatch):
    """`fastest_fp32`'s timer replaced by given seconds per call; the runtimes it was asked to time, per call."""
    asked: list[list[str]] = []

    def set_to(seconds: dict[str, float]) -> list[list[str]]:
        def timer(calls):
            asked.append(list(calls))
            return {name: seconds[name] for name in calls}

        monkeypatch.setattr(runtimes_module, "seconds_per_call", timer)
        return asked

    return set_to


@pytest.mark.slow
@needs_both
def test_the_fastest_runtime_is_kept_per_network_and_batch_and_timed_again_where_the_cache_is_cut_short(
    tmp_path, monkeypatch, timings
):
    monkeypatch.setenv("BEVMOD_CACHE", str(tmp_path))
    asked = timings({"torch": 0.03, "onnxruntime": 0.01, "openvino": 0.02})
    checkpoint = checkpoint_of("learned")
    choice, network = fastest_fp32(checkpoint, 1)
    assert choice.runtime == "onnxruntime" and network is not None and network.runtime == "onnxruntime"
    assert "onnxruntime 100.0, openvino 50.0, torch 33.3" in choice.why and "now" in choice.why
    timings({"torch": 0.001, "onnxruntime": 0.01, "openvino": 0.02})  # would now choose torch, if it timed
    again, network = fastest_fp32(checkpoint_of("learned", seed=1), 1)  # other weights, the same network
    assert (again.runtime, network) == ("onnxruntime", None) and "earlier" in again.why
    assert len(asked) == 1 and asked[0] == ["torch", "onnxruntime", "openvino"]
    assert fastest_fp32(checkpoint, 16)[0].runtime == "torch" and len(asked) == 2  # another batch: timed
    (kept,) = [p for p in runtime_cache().glob("*.json") if json.loads(p.read_text())["batch"] == 1]
    kept.write_text('{"runtime": "onnx')  # cut short
    assert fastest_fp32(checkpoint, 1)[0].runtime == "torch" and len(asked) == 3
    assert not list(runtime_cache().glob("*.partial"))


@pytest.mark.slow
@needs_both
def test_flip_averaging_times_the_frames_the_network_sees_and_no_cache_times_every_time(monkeypatch, timings):
    monkeypatch.setenv("BEVMOD_CACHE", "")
    asked = timings({"torch": 0.03, "onnxruntime": 0.02, "openvino": 0.01})
    checkpoint = checkpoint_of("learned")
    predictor = Predictor(checkpoint, "cpu", "fp32", runtime="auto", flip_average=True, batch_size=4)
    assert predictor.runtime == "openvino" and "at batch 8" in predictor.runtime_choice.why
    Predictor(checkpoint, "cpu", "fp32", runtime="auto", batch_size=4)
    assert len(asked) == 2 and runtime_cache() is None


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
