"""Backends: the real Middlebury pair, a known translation, the scale, and the registry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from flow_frames import SlidingTexture

from bevmod_core.errors import ConfigError
from bevmod_flow import BACKENDS, DISFlow, FlowConfig, compute_flow, endpoint_error, read_flo, register_backend

CLASSICAL = sorted(name for name, entry in BACKENDS.items() if not entry.learned)  # RAFT: test_raft.py


def _rubberwhale(flow_sample):
    pair = [
        cv2.cvtColor(cv2.imread(str(flow_sample / "other-data/RubberWhale" / name)), cv2.COLOR_BGR2RGB)
        for name in ("frame10.png", "frame11.png")
    ]
    return pair, read_flo(flow_sample / "other-gt-flow/RubberWhale/flow10.flo")


def test_default_backend_on_rubberwhale(flow_sample):
    # DIS tuned measures 0.226 px (fast 0.440, zero flow 1.256); the bound leaves room for OpenCV versions.
    (prev, nxt), truth = _rubberwhale(flow_sample)
    assert endpoint_error(compute_flow(prev, nxt), truth) < 0.35


@pytest.mark.parametrize(
    ("backend", "preset", "bound"),
    [("dis", "ultrafast", 0.8), ("dis", "fast", 0.7), ("dis", "medium", 0.35), ("farneback", "opencv", 0.55)],
)
def test_every_preset_beats_zero_flow_on_rubberwhale(flow_sample, backend, preset, bound):
    (prev, nxt), truth = _rubberwhale(flow_sample)
    error = endpoint_error(compute_flow(prev, nxt, FlowConfig(backend=backend, preset=preset)), truth)
    assert error < bound < endpoint_error(np.zeros_like(truth), truth)


@pytest.mark.parametrize("backend", CLASSICAL)
def test_a_translation_is_recovered(backend):
    texture = SlidingTexture(size=(96, 64), shift=(2.0, -1.0))
    drive = texture.frames[0].drive
    flow = compute_flow(texture.image(drive, 3), texture.image(drive, 4), FlowConfig(backend=backend))
    assert flow.shape == (64, 96, 2) and flow.dtype == np.float32
    inner = flow[12:-12, 12:-12].reshape(-1, 2)
    np.testing.assert_allclose(np.median(inner, axis=0), [2.0, -1.0], atol=0.15)


def test_scale_gives_flow_in_pixels_of_the_scaled_grid():
    texture = SlidingTexture(size=(128, 96), shift=(4.0, 2.0))
    drive = texture.frames[0].drive
    flow = compute_flow(texture.image(drive, 1), texture.image(drive, 2), FlowConfig(scale=0.5))
    assert flow.shape == (48, 64, 2)
    np.testing.assert_allclose(np.median(flow[8:-8, 8:-8].reshape(-1, 2), axis=0), [2.0, 1.0], atol=0.15)


def test_params_name_the_preset_and_every_setting():
    medium = DISFlow("medium")
    assert medium.params["preset"] == "medium" and medium.params["patch_stride"] == 3
    assert DISFlow("medium", patch_stride=5).params["patch_stride"] == 5
    assert (
        FlowConfig(preset="medium", params={"patch_stride": 5}).make_backend().params
        == DISFlow("medium", patch_stride=5).params
    )
    assert FlowConfig().make_backend().params["preset"] == DISFlow.DEFAULT_PRESET


@pytest.mark.parametrize(
    "make",
    [
        lambda: FlowConfig(backend="flownet2"),
        lambda: FlowConfig(scale=0),
        lambda: FlowConfig(scale=1.5),
        lambda: FlowConfig(preset="slow").make_backend(),
        lambda: FlowConfig(params={"patch": 3}).make_backend(),
    ],
)
def test_bad_configs_are_config_errors(make):
    with pytest.raises(ConfigError):
        make()


def test_bad_images_are_config_errors():
    image = np.zeros((32, 48, 3), np.uint8)
    with pytest.raises(ConfigError, match="differ in size"):
        compute_flow(image, np.zeros((32, 40, 3), np.uint8))
    with pytest.raises(ConfigError, match="RGB uint8"):
        compute_flow(image.astype(np.float32), image.astype(np.float32))
    with pytest.raises(ConfigError, match="RGB uint8"):
        compute_flow(image[..., :2], image[..., :2])


def test_a_grey_frame_is_taken_as_its_prepared_form():
    """The stage converts each frame to grey once (`prepare`) and gives the backends that: the flow is the same."""
    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (0, 0), 2)
    b = np.roll(a, 2, axis=1)
    for backend in ("dis", "farneback"):
        config = FlowConfig(backend=backend)
        made = config.make_backend()
        grey_a, grey_b = made.prepare(a), made.prepare(b)
        assert grey_a.ndim == 2
        np.testing.assert_array_equal(made(grey_a, grey_b), compute_flow(a, b, config))


class _ConstantFlow:
    """A backend from outside the package: flow = a constant it is given."""

    name = "constant"

    def __init__(self, preset: str = "one", u: float = 1.0):
        self.params = {"preset": preset, "u": u}

    def __call__(self, prev_rgb, next_rgb):
        flow = np.zeros((*prev_rgb.shape[:2], 2), np.float32)
        flow[..., 0] = self.params["u"]
        return flow


def test_a_registered_backend_is_used_by_name():
    register_backend("constant", _ConstantFlow, ("one",), "one")
    try:
        flow = compute_flow(
            np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.uint8), FlowConfig("constant", params={"u": 3.0})
        )
        assert (flow[..., 0] == 3).all() and (flow[..., 1] == 0).all()
    finally:
        del BACKENDS["constant"]


@pytest.mark.parametrize("backend", CLASSICAL)
def test_the_result_does_not_depend_on_opencv_threads(backend):
    texture = SlidingTexture(size=(320, 96))
    drive = texture.frames[0].drive
    pair = texture.image(drive, 1), texture.image(drive, 2)
    threads = cv2.getNumThreads()
    try:
        cv2.setNumThreads(1)
        single = compute_flow(*pair, FlowConfig(backend=backend))
        cv2.setNumThreads(4)
        several = compute_flow(*pair, FlowConfig(backend=backend))
    finally:
        cv2.setNumThreads(threads)
    np.testing.assert_array_equal(single, several)
