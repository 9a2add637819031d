"""`Predictor`: the one path from a camera frame (and its predecessor) to BEV probabilities and decisions.

``predictor(image, P, previous)`` runs the steps every consumer shares, in
order: the flow from the previous frame (the function the caller passes, e.g.
`bevmod_flow.FlowConfig.make_function`; rounded to the flow cache's float16,
so the network sees what it trained on), the network's inputs
(`bevmod_model.inputs.network_inputs`), the network at the chosen precision,
the sigmoid, and for a front-view head the IPM projection onto the road (the
paper's baseline). `bevmod eval` scores and times through these methods,
`bevmod predict` and the demo run them frame by frame, so what is reported is
what runs. Decisions use the threshold the checkpoint carries (chosen on its
validation drives) unless another is given. With flip averaging the network
also sees each frame's mirror image, and the two outputs are averaged
(`bevmod_model.mirror`): twice the network's work for a better estimate. It
is on where the checkpoint chose it on its validation drives
(``record.flip_average``) unless ``flip_average`` says otherwise, and each
setting decides at the threshold chosen for it.

The network runs in a runtime: ``torch`` (the checkpoint's module), or the
network exported to ONNX and run by ``onnxruntime`` or ``openvino``
(`bevmod_model.runtimes`; ``exported`` names a file `bevmod export` made from
this checkpoint, else it is exported once into the export cache; ``openvino``
at precision ``int8`` quantizes it on the ``calibration`` batches); ``auto``
takes the fastest that keeps the decisions (`bevmod_model.runtimes.choose_runtime`; in fp32
on a CPU the fastest installed at ``batch_size`` frames per call, timed once,
`bevmod_model.runtimes.fastest_fp32`), and ``runtime_choice`` says which ran and why. Every other step stays the
same, so the runtime changes the network's arithmetic only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from bevmod_core.flowcache import FLOW_DTYPE
from bevmod_model.checkpoint import Checkpoint
from bevmod_model.inputs import network_inputs
from bevmod_model.ipm import warp_to_bev
from bevmod_model.mirror import check_mirrorable, flip_averaged, mirrored_inputs
from bevmod_model.runtime import choose_device, inference, memory_format
from bevmod_model.runtimes import AUTO, Calibration, Network, RuntimeChoice, choose_runtime, fastest_fp32, open_network

FlowFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (previous RGB, RGB) -> (h, w, 2) flow


@dataclass(frozen=True)
class Prediction:
    """One frame's output: BEV probabilities and, for a front-view head, the image-plane ones before IPM."""

    bev: np.ndarray  # float32 (2, rows, cols): moving, static, on the model's grid
    front: np.ndarray | None  # float32 (2, H, W) at the input size, head "front" only
    threshold: float

    @property
    def moving(self) -> np.ndarray:
        return self.bev[0] >= self.threshold

    @property
    def static(self) -> np.ndarray:
        return self.bev[1] >= self.threshold


class Predictor:
    """A checkpoint's network on a device at a precision, with the flow it needs; see the module's docstring."""

    def __init__(
        self,
        checkpoint: Checkpoint,
        device: str | torch.device = "auto",
        precision: str = "fp32",
        flow: FlowFunction | None = None,
        threshold: float | None = None,
        runtime: str = "torch",
        exported: str | Path | None = None,
        calibration: Calibration | None = None,
        flip_average: bool | None = None,
        batch_size: int = 1,
    ):
        record = checkpoint.record
        self.flip_average = record.flip_average if flip_average is None else flip_average
        if self.flip_average:
            check_mirrorable(checkpoint.config)
        self.checkpoint = checkpoint
        self.config = checkpoint.config
        self.device = device if isinstance(device, torch.device) else choose_device(device)
        self.flow = flow
        self.threshold = record.threshold_for(self.flip_average) if threshold is None else threshold
        self.runtime_choice: RuntimeChoice = choose_runtime(runtime, precision, self.device, checkpoint.config)
        opened: Network | None = None
        if self.runtime_choice.runtime == AUTO:  # timed: what the network sees per call, twice the frames if mirrored
            frames = batch_size * (2 if self.flip_average else 1)
            self.runtime_choice, opened = fastest_fp32(checkpoint, frames, exported)
        self.runtime, self.precision = self.runtime_choice.runtime, self.runtime_choice.precision
        self.net: Network  # (rgb, motion, P) -> logits: the torch module, or the export in another runtime
        self.memory_format = memory_format(self.device, bf16=self.precision == "bf16")
        if self.runtime == "torch":
            net = checkpoint.model.to(self.device)
            self.net = net.to(memory_format=self.memory_format).eval()  # type: ignore[call-overload]
        else:
            self.net = opened or open_network(
                checkpoint, self.runtime, self.precision, self.device, exported, calibration
            )

    @property
    def needs_previous(self) -> bool:
        """Whether a frame needs its predecessor (flow or the previous frame as motion input)."""
        return self.config.motion != "none"

    def flow_field(self, previous: np.ndarray, image: np.ndarray) -> np.ndarray:
        """The flow from ``previous`` to ``image``, stored-and-read as the flow cache stores it (float16)."""
        if self.flow is None:
            raise ValueError("this predictor was made without a flow function, and the network takes flow")
        return self.flow(previous, image).astype(FLOW_DTYPE).astype(np.float32)

    def inputs(
        self,
        image: np.ndarray,
        P: np.ndarray,
        previous: np.ndarray | None = None,
        field: np.ndarray | None = None,
        camera_motion: np.ndarray | None = None,
    ) -> dict[str, Tensor]:
        """The network's inputs for one frame (no batch axis); flow is computed when needed and not given.

        ``camera_motion`` (`bevmod_core.geometry.camera_motion`) for a network with ego-motion inputs.
        """
        if self.config.motion == "flow" and field is None:
            if previous is None:
                raise ValueError("motion 'flow' needs the previous frame (or its flow field)")
            field = self.flow_field(previous, image)
        return network_inputs(self.config, image, P, previous, field, camera_motion)

    def network(self, batch: dict[str, Tensor]) -> Tensor:
        """Probabilities (B, 2, ...) in the head's space: the BEV grid, or the image plane for head "front"."""
        if not self.flip_average:
            return self._network(batch)
        mirrored = mirrored_inputs(batch, self.config.motion)
        both = self._network({key: torch.cat([batch[key], mirrored[key]]) for key in mirrored})  # one pass, 2B
        plain, of_mirror = both.chunk(2)
        return flip_averaged(plain, of_mirror, batch["P"], self.config.head)

    def _network(self, batch: dict[str, Tensor]) -> Tensor:
        if self.runtime != "torch":  # the runtime brings its own precision and memory layout
            return torch.sigmoid(self.net(batch["rgb"], batch.get("motion"), batch["P"]).to(self.device))
        rgb = batch["rgb"].to(self.device, memory_format=self.memory_format)
        motion = batch.get("motion")
        if motion is not None:
            motion = motion.to(self.device, memory_format=self.memory_format)
        with inference(self.device, self.precision):
            logits = self.net(rgb, motion, batch["P"].to(self.device))
        return torch.sigmoid(logits.float())

    def to_bev(self, prob: Tensor, P: Tensor) -> Tensor:
        """BEV probabilities: as they are for head "bev"; projected onto the road by IPM for head "front"."""
        if self.config.head == "bev":
            return prob
        config = self.config
        with torch.inference_mode():
            return warp_to_bev(prob, P.to(prob.device), config.grid, config.camera_height, config.pitch)

    def batch(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """BEV probabilities (B, 2, rows, cols) of a batch of inputs, and the image-plane ones of a front head."""
        prob = self.network(batch)
        front = prob if self.config.head == "front" else None
        return self.to_bev(prob, batch["P"]), front

    def __call__(
        self,
        image: np.ndarray,
        P: np.ndarray,
        previous: np.ndarray | None = None,
        field: np.ndarray | None = None,
        camera_motion: np.ndarray | None = None,
    ) -> Prediction:
        """One frame: RGB uint8 ``image``, ``P`` (3, 4) projecting into it, its predecessor (and optionally its flow),
        the camera's motion from the predecessor for a network with ego-motion inputs."""
        batch = {key: value[None] for key, value in self.inputs(image, P, previous, field, camera_motion).items()}
        bev, front = self.batch(batch)
        return Prediction(
            bev=bev[0].cpu().numpy(), front=None if front is None else front[0].cpu().numpy(), threshold=self.threshold
        )
