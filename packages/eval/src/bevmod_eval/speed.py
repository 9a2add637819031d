"""Speed: the network alone, and the whole causal pipeline of one frame through `Predictor`, in frames per second.

Times are wall-clock (``time.perf_counter``), after warm-up runs, under
``torch.inference_mode``, with the device synchronised before each reading on
CUDA, so a figure is the time until the prediction is usable on the host.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import Any

import torch

from bevmod_core.labels import LabelsReader
from bevmod_eval.schema import ModelSpeed, PipelineSpeed
from bevmod_model import Predictor
from bevmod_model.runtime import cpu_model


def device_info(device: torch.device) -> dict[str, Any]:
    """What ran the timings, in words and numbers."""
    info: dict[str, Any] = {"type": device.type, "torch_threads": torch.get_num_threads()}
    if device.type == "cuda":
        info["name"] = torch.cuda.get_device_name(device)
    else:
        info["cpu_count"] = os.cpu_count()
        info["name"] = f"CPU {cpu_model()} ({os.cpu_count()} cores, {torch.get_num_threads()} torch threads)"
    return info


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_calls(call: Callable[[], Any], device: torch.device, warmup: int, iterations: int) -> float:
    """Seconds per call of ``call``, averaged over ``iterations`` timed calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        call()
    synchronize(device)
    start = time.perf_counter()
    for _ in range(iterations):
        call()
    synchronize(device)
    return (time.perf_counter() - start) / iterations


def model_speed(
    predictor: Predictor, P: torch.Tensor, batch_sizes: tuple[int, ...], warmup: int, iterations: int
) -> dict[str, ModelSpeed]:
    """The network alone (`Predictor.network`: the predictor's device, precision and memory format), per batch size.

    Random inputs of the input size; ``P`` (3, 4) projects into the input size (the view transforms "ipm" and
    "lift" use it; its values do not change the work done).
    """
    config = predictor.config
    width, height = config.input_size
    results = {}
    for batch in batch_sizes:
        inputs = {"rgb": torch.randn(batch, 3, height, width), "P": P.float().expand(batch, 3, 4)}
        if config.motion_channels:
            inputs["motion"] = torch.randn(batch, config.motion_channels, height, width)
        seconds = time_calls(functools.partial(predictor.network, inputs), predictor.device, warmup, iterations)
        results[str(batch)] = ModelSpeed(ms_per_batch=1000 * seconds, fps=batch / seconds)
    return results


# What the pipeline fps counts: flow from the previous frame, the input tensors, the network (with its sigmoid),
# the IPM projection of a front-view head, the decision on the host. Reading (decoding) a frame is reported apart:
# a camera delivers decoded frames.
PIPELINE_STAGES = ("flow", "inputs", "network", "ipm", "output")


def pipeline_speed(
    predictor: Predictor, labels: LabelsReader, drive: str, frames: list[int], warmup: int
) -> PipelineSpeed:
    """``frames`` of ``drive`` one at a time, each with its predecessor, through the predictor's own steps.

    The steps are those `Predictor.__call__` chains (what `bevmod predict` runs), timed one by one.
    """
    P = labels.camera(drive).P
    timer = StageTimer(predictor.device)
    with timer("read"):
        previous = labels.image(drive, frames[0])
    warmup = min(warmup, len(frames) - 2)  # at least one timed frame
    for count, frame in enumerate(frames[1:]):
        if count == warmup:
            timer.reset()
        with timer("read"):  # the pose, as a car's odometry would hand it over
            image = labels.image(drive, frame)
            ego = labels.camera_motion(drive, frame) if predictor.config.ego_motion else None
        field = None
        if predictor.config.motion == "flow":
            with timer("flow"):
                field = predictor.flow_field(previous, image)
        with timer("inputs"):
            batch = {key: value[None] for key, value in predictor.inputs(image, P, previous, field, ego).items()}
        with timer("network"):
            prob = predictor.network(batch)
        with timer("ipm"):
            bev = predictor.to_bev(prob, batch["P"])
        with timer("output"):
            (bev[0] >= predictor.threshold).cpu().numpy()
        timer.frames += 1
        previous = image
    return timer.summary(PIPELINE_STAGES, drive)


class StageTimer:
    """Wall-clock seconds per named stage of a per-frame loop: ``with timer("flow"): ...``."""

    def __init__(self, device: torch.device):
        self.device = device
        self.seconds: dict[str, float] = {}
        self.frames = 0
        self._stage: str | None = None
        self._start = 0.0

    def __call__(self, stage: str) -> StageTimer:
        self._stage = stage
        return self

    def __enter__(self) -> None:
        self._start = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        synchronize(self.device)
        assert self._stage is not None
        self.seconds[self._stage] = self.seconds.get(self._stage, 0.0) + time.perf_counter() - self._start

    def reset(self) -> None:
        """Forget the warm-up frames."""
        self.seconds.clear()
        self.frames = 0

    def summary(self, counted: tuple[str, ...], drive: str) -> PipelineSpeed:
        """ms per frame of every stage, and fps of the ``counted`` stages together."""
        frames = max(self.frames, 1)
        per_frame = {stage: 1000 * s / frames for stage, s in self.seconds.items()}
        total_ms = sum(per_frame.get(stage, 0.0) for stage in counted)
        return PipelineSpeed(per_frame, 1000 / total_ms if total_ms > 0 else None, self.frames, drive)
