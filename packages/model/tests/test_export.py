"""Export to ONNX and the runtimes that run it: parity with PyTorch, the metadata that refuses a wrong pair, errors.

Tests that need onnxruntime or openvino skip with the reason where the extra is not installed.
"""

import importlib.util

import numpy as np
import pytest
import torch

from bevmod_core.errors import ConfigError, InputError, StaleArtifactError
from bevmod_model import Checkpoint, Predictor, TrainingRecord, build_model
from bevmod_model import export as export_module
from bevmod_model.export import (
    EXPORT_FORMAT,
    ExportError,
    MissingExtraError,
    check_export,
    export_onnx,
    inverse_3x3,
    pooling_matrix,
    read_metadata,
    weights_digest,
)
from bevmod_model.runtime import cpu_has_bf16
from bevmod_model.runtimes import (
    QUANTIZED_TYPES,
    OnnxRuntimeNetwork,
    OpenVinoNetwork,
    quantize_int8,
    runtime_precision,
)

from .helpers import KITTI_P, KITTI_SIZE, inputs, light_config

HAS_EXPORTER = all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript"))
needs_exporter = pytest.mark.skipif(not HAS_EXPORTER, reason="onnx/onnxscript not installed (bevmod-model[onnx])")
needs_ort = pytest.mark.skipif(
    not HAS_EXPORTER or importlib.util.find_spec("onnxruntime") is None,
    reason="onnxruntime not installed (pip install 'bevmod-model[onnx]')",
)
needs_openvino = pytest.mark.skipif(
    not HAS_EXPORTER or importlib.util.find_spec("openvino") is None,
    reason="openvino not installed (pip install 'bevmod-model[openvino]')",
)
needs_int8 = pytest.mark.skipif(
    not HAS_EXPORTER or not all(importlib.util.find_spec(m) for m in ("openvino", "nncf")),
    reason="openvino or nncf not installed (pip install 'bevmod-model[int8]')",
)

# The exportable variants of bevmod_train's table, as small random networks (lift with few bins: quicker to trace;
# "depth" is lift with a supervised depth net, the same graph at inference).
VARIANTS = {
    "flow": {},
    "rgb_prev": {"motion": "rgb_prev"},
    "rgb": {"motion": "none"},
    "front": {"head": "front", "view_transform": "none"},
    "ipm": {"view_transform": "ipm"},
    "lift": {"view_transform": "lift", "lift_depth_bins": 4},
}
RECORD = TrainingRecord(variant="flow", threshold=0.37, threshold_chosen_on="validation drives d2")


def checkpoint_of(variant: str, seed: int = 0) -> Checkpoint:
    config = light_config(**VARIANTS[variant])
    torch.manual_seed(seed)
    model = build_model(config)
    with torch.no_grad():  # BatchNorm statistics away from 0/1, so that eval mode is not the identity
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
    return Checkpoint(model, config, RECORD, "test")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Each variant's checkpoint and its ONNX file, exported once for the module."""
    folder = tmp_path_factory.mktemp("onnx")
    cache = {}

    def get(variant: str) -> tuple[Checkpoint, object]:
        if variant not in cache:
            checkpoint = checkpoint_of(variant)
            cache[variant] = (checkpoint, export_onnx(checkpoint, folder / f"{variant}.onnx"))
        return cache[variant][0], folder / f"{variant}.onnx"

    return get


def another_camera(P: torch.Tensor) -> torch.Tensor:
    """A level camera of another focal length and principal point."""
    P = P.clone()
    P[:, :2, :3] *= 1.2
    P[:, 0, 2] -= 7.0
    return P


def skewed(P: torch.Tensor) -> torch.Tensor:
    """A P whose rays' x depends on the row: lift's general splat in torch, not its column shortcut."""
    P = P.clone()
    P[:, 0, 1] = 0.3 * P[:, 0, 0]
    return P


def torch_probabilities(checkpoint: Checkpoint, rgb, motion, P) -> np.ndarray:
    with torch.inference_mode():
        return torch.sigmoid(checkpoint.model.eval()(rgb, motion, P)).numpy()


@needs_ort
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_onnx_runtime_gives_pytorch_probabilities_at_any_batch(exported, variant):
    checkpoint, path = exported(variant)
    network = OnnxRuntimeNetwork(path, "fp32", torch.device("cpu"))
    assert network.names == (["rgb", "P"] if variant == "rgb" else ["rgb", "motion", "P"])
    for batch in (1, 3):
        rgb, motion, P = inputs(checkpoint.config, batch=batch, seed=batch)
        for camera in (P, another_camera(P)):
            expected = torch_probabilities(checkpoint, rgb, motion, camera)
            got = torch.sigmoid(network(rgb, motion, camera)).numpy()
            assert got.shape == expected.shape
            assert np.abs(got - expected).max() < 1e-4


@needs_ort
def test_only_the_geometric_views_read_P_in_the_graph(exported):
    for variant, uses_P in (("flow", False), ("ipm", True), ("lift", True)):
        checkpoint, path = exported(variant)
        network = OnnxRuntimeNetwork(path, "fp32", torch.device("cpu"))
        rgb, motion, P = inputs(checkpoint.config, batch=1)
        changed = (network(rgb, motion, P) - network(rgb, motion, another_camera(P))).abs().max()
        assert (changed > 1e-4) == uses_P


@needs_ort
def test_a_lift_export_refuses_a_camera_its_column_splat_cannot_take(exported):
    checkpoint, path = exported("lift")
    network = OnnxRuntimeNetwork(path, "fp32", torch.device("cpu"))
    rgb, motion, P = inputs(checkpoint.config, batch=1)
    with pytest.raises(ConfigError, match="not a level camera without skew") as caught:
        network(rgb, motion, skewed(P))
    assert "\n" not in str(caught.value)
    assert "level camera" in read_metadata(path).export["lift_splat"]


@needs_ort
def test_a_pitched_lift_export_takes_every_camera(tmp_path):
    config = light_config(view_transform="lift", lift_depth_bins=2, pitch=0.05)
    checkpoint = Checkpoint(build_model(config), config, RECORD, "test")
    export_onnx(checkpoint, tmp_path / "pitched.onnx")
    assert read_metadata(tmp_path / "pitched.onnx").export["lift_splat"] == "general: every P"
    network = OnnxRuntimeNetwork(tmp_path / "pitched.onnx", "fp32", torch.device("cpu"))
    rgb, motion, P = inputs(config, batch=2)
    for camera in (P, skewed(P)):
        expected = torch_probabilities(checkpoint, rgb, motion, camera)
        assert np.abs(torch.sigmoid(network(rgb, motion, camera)).numpy() - expected).max() < 1e-4


@needs_exporter
def test_the_file_carries_config_weights_threshold_and_provenance(exported):
    checkpoint, path = exported("ipm")
    metadata = read_metadata(path)
    assert metadata.config == checkpoint.config
    assert metadata.record == RECORD and metadata.record.threshold == 0.37
    assert metadata.weights_sha256 == weights_digest(checkpoint.model)
    assert metadata.export["inputs"] == ["rgb", "motion", "P"] and metadata.export["output"] == "logits"
    assert metadata.export["versions"]["torch"] == torch.__version__
    assert check_export(path, checkpoint) == metadata
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []  # written atomically


@needs_exporter
def test_an_export_of_another_checkpoint_is_refused_in_one_line(exported):
    checkpoint, path = exported("flow")
    other_weights = checkpoint_of("flow", seed=1)
    with pytest.raises(StaleArtifactError, match="the weights differ") as caught:
        check_export(path, other_weights)
    assert "\n" not in str(caught.value)
    other_config = checkpoint_of("ipm")
    with pytest.raises(StaleArtifactError, match="view_transform: 'learned' != 'ipm'"):
        check_export(path, other_config)
    other_threshold = Checkpoint(checkpoint.model, checkpoint.config, TrainingRecord(threshold=0.6), "test")
    with pytest.raises(StaleArtifactError, match=r"threshold 0\.37 != 0\.6"):
        check_export(path, other_threshold)


@needs_exporter
def test_a_file_that_is_no_bevmod_export_is_refused(tmp_path):
    import onnx

    plain = tmp_path / "plain.onnx"
    graph = onnx.helper.make_graph([], "empty", [], [])
    onnx.save(onnx.helper.make_model(graph), str(plain))
    with pytest.raises(InputError, match=EXPORT_FORMAT):
        read_metadata(plain)
    (tmp_path / "garbage.onnx").write_bytes(b"\x00not protobuf" * 10)
    with pytest.raises(InputError, match="not a readable ONNX file"):
        read_metadata(tmp_path / "garbage.onnx")
    with pytest.raises(InputError, match="does not exist"):
        read_metadata(tmp_path / "missing.onnx")


@needs_exporter
def test_a_network_the_exporter_cannot_write_fails_in_one_line_saying_why(tmp_path, monkeypatch):
    # Without the lift adaptation, the column shortcut's test of P's values cannot be traced.
    monkeypatch.setattr(export_module, "exportable", lambda model: model.eval())
    with pytest.raises(ExportError, match=r"view transform 'lift'.*data-dependent") as caught:
        export_onnx(checkpoint_of("lift"), tmp_path / "lift.onnx")
    assert "\n" not in caught.value.one_line()
    assert list(tmp_path.iterdir()) == []


@needs_ort
@pytest.mark.parametrize("variant", ["front", "lift"])
def test_the_predictor_gives_the_same_prediction_in_onnx_runtime(exported, variant):
    checkpoint, path = exported(variant)
    gen = np.random.default_rng(0)
    image, previous = (gen.integers(0, 256, (*KITTI_SIZE[::-1], 3), dtype=np.uint8) for _ in range(2))
    field = gen.normal(0, 3, (*KITTI_SIZE[::-1], 2)).astype(np.float32)
    reference = Predictor(checkpoint, "cpu")(image, KITTI_P, previous, field)
    runtime = Predictor(checkpoint, "cpu", runtime="onnxruntime", exported=path)
    got = runtime(image, KITTI_P, previous, field)
    assert runtime.runtime == "onnxruntime" and runtime.precision == "fp32"
    assert got.threshold == reference.threshold == 0.37
    assert np.abs(got.bev - reference.bev).max() < 1e-4  # IPM of a front head included
    assert (got.front is None) == (variant != "front")


@needs_ort
def test_without_a_file_the_predictor_exports_the_checkpoint_itself(tmp_path):
    checkpoint = checkpoint_of("rgb")
    rgb, _, P = inputs(checkpoint.config, batch=2)
    batch = {"rgb": rgb, "P": P}
    expected = Predictor(checkpoint, "cpu").network(batch)
    assert (Predictor(checkpoint, "cpu", runtime="onnxruntime").network(batch) - expected).abs().max() < 1e-4


@needs_openvino
@pytest.mark.parametrize("variant", ["flow", "lift"])
def test_openvino_fp32_gives_pytorch_probabilities(exported, variant):
    checkpoint, path = exported(variant)
    network = OpenVinoNetwork(path, "fp32", torch.device("cpu"))
    for batch in (1, 3):
        rgb, motion, P = inputs(checkpoint.config, batch=batch, seed=batch)
        expected = torch_probabilities(checkpoint, rgb, motion, P)
        assert np.abs(torch.sigmoid(network(rgb, motion, P)).numpy() - expected).max() < 1e-4


@needs_openvino
@pytest.mark.skipif(not cpu_has_bf16(), reason="this CPU computes no bf16 (no AMX or AVX512-BF16)")
def test_openvino_bf16_runs_in_bf16_and_stays_close(exported):
    checkpoint, path = exported("flow")
    rgb, motion, P = inputs(checkpoint.config, batch=2)
    expected = torch_probabilities(checkpoint, rgb, motion, P)
    probabilities = torch.sigmoid(OpenVinoNetwork(path, "bf16", torch.device("cpu"))(rgb, motion, P)).numpy()
    difference = np.abs(probabilities - expected)
    assert 1e-4 < difference.max() < 0.05  # bf16 arithmetic (not fp32 in disguise), and close


def calibration_of(config, batches: int = 4) -> list[dict]:
    return [
        dict(zip(("rgb", "motion", "P"), inputs(config, batch=2, seed=100 + k), strict=True)) for k in range(batches)
    ]


def quantized_consumers(model) -> set[str]:
    """The op types whose inputs an OpenVINO model quantizes (the consumers of its FakeQuantize nodes that read
    values: ShapeOf reads the shape only)."""
    consumers = {
        target.get_node().get_type_name()
        for op in model.get_ops()
        if op.get_type_name() == "FakeQuantize"
        for output in op.outputs()
        for target in output.get_target_inputs()
    }
    return consumers - {"ShapeOf"}


@needs_int8
@pytest.mark.parametrize("variant", ["flow", "lift", "ipm"])
def test_int8_quantizes_the_convolutions_and_leaves_the_geometry_in_float(exported, variant):
    import openvino as ov

    checkpoint, path = exported(variant)
    model = ov.Core().read_model(str(path))
    quantized = quantize_int8(model, calibration_of(checkpoint.config))
    consumers = quantized_consumers(quantized)
    assert {"Convolution", "ConvolutionBackpropData"} <= consumers <= QUANTIZED_TYPES  # no MatMul of rays, no sampling


@needs_int8
def test_openvino_int8_runs_int8_convolutions_and_stays_close(exported):
    checkpoint, path = exported("flow")
    network = OpenVinoNetwork(path, "int8", torch.device("cpu"), calibration_of(checkpoint.config))
    executed = {
        op.get_rt_info()["runtimePrecision"].astype(str)
        for op in network.compiled.get_runtime_model().get_ops()
        if op.get_rt_info()["layerType"].astype(str) == "Convolution"
    }
    assert {p.lower() for p in executed} & {"i8", "u8"}, executed
    rgb, motion, P = inputs(checkpoint.config, batch=3, seed=7)
    difference = np.abs(
        torch.sigmoid(network(rgb, motion, P)).numpy() - torch_probabilities(checkpoint, rgb, motion, P)
    )
    assert difference.max() > 1e-4 and difference.mean() < 0.02  # int8 arithmetic, and close on average


@needs_int8
def test_openvino_int8_of_lift_keeps_its_geometry_in_float32(exported):
    checkpoint, path = exported("lift")
    predictor = Predictor(checkpoint, "cpu", "int8", runtime="openvino", exported=path,
                          calibration=calibration_of(checkpoint.config))  # fmt: skip
    compiled = predictor.net.compiled  # type: ignore[union-attr]
    assert compiled.get_property("INFERENCE_PRECISION_HINT").to_string() == "f32"
    rgb, motion, P = inputs(checkpoint.config, batch=2, seed=7)
    probabilities = predictor.network({"rgb": rgb, "motion": motion, "P": P}).numpy()
    assert np.abs(probabilities - torch_probabilities(checkpoint, rgb, motion, P)).mean() < 0.02


def test_openvino_keeps_the_geometry_of_ipm_and_lift_out_of_bf16():
    cpu = torch.device("cpu")
    for variant in ("ipm", "lift"):
        config = checkpoint_of(variant).config
        with pytest.raises(ConfigError, match="geometry in bf16") as caught:
            runtime_precision("openvino", "bf16", cpu, config)
        assert variant in caught.value.message
        assert runtime_precision("openvino", "auto", cpu, config) == "fp32"
        assert runtime_precision("openvino", "int8", cpu, config) == "int8"
        assert runtime_precision("torch", "bf16", cpu, config) == "bf16"  # torch keeps the geometry in float32
    assert runtime_precision("openvino", "bf16", cpu, checkpoint_of("flow").config) == "bf16"


def test_int8_is_openvinos_and_needs_calibration_frames(monkeypatch):
    cpu = torch.device("cpu")
    assert runtime_precision("openvino", "int8", cpu) == "int8"
    for runtime in ("torch", "onnxruntime"):
        with pytest.raises(ConfigError, match=f"int8 runs in OpenVINO only, not in {runtime}"):
            runtime_precision(runtime, "int8", cpu)
    if HAS_EXPORTER and all(importlib.util.find_spec(m) for m in ("openvino", "nncf")):
        with pytest.raises(ConfigError, match="int8 needs calibration frames"):
            Predictor(checkpoint_of("rgb"), "cpu", "int8", runtime="openvino")
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "nncf" else find_spec(name, *a))
    with pytest.raises(MissingExtraError, match=r"pip install 'bevmod-model\[int8\]'"):
        Predictor(checkpoint_of("rgb"), "cpu", "int8", runtime="openvino", calibration=calibration_of(light_config()))


@pytest.mark.parametrize(("size", "out"), [(13, 5), (7, 25), (128, 100), (416, 80), (26, 26)])
def test_the_exported_pooling_is_adaptive_average_pooling(size, out):
    maps = torch.randn(2, 3, size, size + 3, generator=torch.Generator().manual_seed(size))
    pooled = pooling_matrix(size, out) @ maps @ pooling_matrix(size + 3, out + 2).T
    assert torch.allclose(pooled, torch.nn.functional.adaptive_avg_pool2d(maps, (out, out + 2)), atol=1e-6)


def test_each_runtime_takes_the_precisions_it_computes():
    cpu = torch.device("cpu")
    assert runtime_precision("onnxruntime", "fp32", cpu) == "fp32"
    assert runtime_precision("onnxruntime", "auto", cpu) == "fp32"
    with pytest.raises(ConfigError, match="onnxruntime runs the exported network in fp32"):
        runtime_precision("onnxruntime", "bf16", cpu)
    assert runtime_precision("openvino", "bf16", cpu) == "bf16"
    assert runtime_precision("openvino", "auto", cpu) == ("bf16" if cpu_has_bf16() else "fp32")
    with pytest.raises(ConfigError, match="openvino runs on the CPU"):
        runtime_precision("openvino", "fp32", torch.device("cuda"))
    with pytest.raises(ConfigError, match="runtime 'tensorrt' is not one of torch, onnxruntime, openvino"):
        runtime_precision("tensorrt", "fp32", cpu)


@pytest.mark.parametrize(("runtime", "extra"), [("onnxruntime", "onnx"), ("openvino", "openvino")])
def test_a_runtime_that_is_not_installed_names_the_extra(monkeypatch, runtime, extra):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == runtime else find_spec(name, *a))
    with pytest.raises(MissingExtraError, match=rf"pip install 'bevmod-model\[{extra}\]'") as caught:
        Predictor(checkpoint_of("rgb"), "cpu", runtime=runtime)
    assert "\n" not in str(caught.value)


def test_the_exporters_inverse_is_torchs():
    gen = torch.Generator().manual_seed(0)
    M = torch.randn(5, 3, 3, generator=gen, dtype=torch.float64) + 3 * torch.eye(3, dtype=torch.float64)
    assert torch.allclose(inverse_3x3(M), torch.linalg.inv(M), atol=1e-12)


def test_the_weights_digest_changes_with_one_weight():
    checkpoint = checkpoint_of("rgb")
    before = weights_digest(checkpoint.model)
    assert weights_digest(checkpoint_of("rgb").model) == before
    with torch.no_grad():
        checkpoint.model.decoder.stages[0].conv.weight[0, 0, 0, 0] += 1e-3
    assert weights_digest(checkpoint.model) != before
