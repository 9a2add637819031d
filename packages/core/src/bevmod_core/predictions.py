"""predictions.mcap: every checkpoint's predictions on the labels' timestamps, to open beside labels.mcap.

Laid out like the labels MCAP (docs/design.md): standard Foxglove protobuf
schemas, one channel per topic and drive (channel metadata ``{"drive": ...}``),
every message of a frame logged at the frame's camera timestamp, and a
metadata record ``bevmod.predictions`` holding the provenance. Topics, with
``<name>`` the checkpoint's name in the report:

=================================  =======================  ==============================================
``/bev/predictions/<name>``        foxglove.Grid            uint8 layers ``moving``, ``static`` (0/1, the
                                                            decisions scored) and ``moving_prob``,
                                                            ``static_prob`` (probability x 255), on the
                                                            labels' grid and pose
``/bev/predictions/<name>/image``  foxglove.CompressedImage the decisions drawn as in the report (PNG)
``/camera/predictions/<name>``     foxglove.CompressedImage head "front" only: the image-plane prediction
                                                            (PNG), before the IPM projection
``/bev/labels/image``              foxglove.CompressedImage the ground truth drawn the same way
=================================  =======================  ==============================================
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from mcap.writer import CompressionType, Writer

from bevmod_core.foxglove import T_camera_grid, compressed_image, protobuf_schema, uint8_grid
from bevmod_core.grid import BEVGrid
from bevmod_core.labels import CHANNEL_DRIVE_KEY, FRAME_CAMERA
from bevmod_core.mcapcheck import metadata_record
from bevmod_core.render import MOVING, STATIC, bev_image, encode_png

METADATA_NAME = "bevmod.predictions"
TOPIC_LABELS_IMAGE = "/bev/labels/image"
LIBRARY = "bevmod-core"


def bev_topic(name: str) -> str:
    return f"/bev/predictions/{name}"


def bev_image_topic(name: str) -> str:
    return f"/bev/predictions/{name}/image"


def camera_topic(name: str) -> str:
    return f"/camera/predictions/{name}"


def front_view_image(moving: np.ndarray, static: np.ndarray) -> np.ndarray:
    """An image-plane prediction drawn like the BEV: red moving over blue static on black."""
    image = np.zeros((*moving.shape, 3), np.uint8)
    image[static] = STATIC
    image[moving] = MOVING
    return image


class PredictionsWriter:
    """Writes predictions.mcap to ``path``: `add_labels` and `add_frame` per frame, in a ``with`` block.

    The file is finished (metadata last) when the block ends normally; the
    caller writes to a temporary path (`bevmod_core.atomic.atomic_path`), so an
    interrupted evaluation leaves no file that looks complete.
    """

    def __init__(self, path: Path, grid: BEVGrid, provenance: dict[str, Any]):
        self.grid = grid
        self._provenance = provenance
        self._file = open(path, "wb")  # noqa: SIM115  # closed in __exit__
        # enable_data_crcs: the data section's CRC also covers the message indexes and the metadata, which no
        # chunk CRC does (`bevmod info --verify` checks it).
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=1 << 20, enable_data_crcs=True)
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[type, int] = {}
        for message_class in (Grid, CompressedImage):
            name, data = protobuf_schema(message_class)
            self._schemas[message_class] = self._writer.register_schema(name, "protobuf", data)
        self._channels: dict[tuple[str, str], int] = {}
        self._T_camera_grid = T_camera_grid(grid)

    def __enter__(self) -> PredictionsWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            if exc_type is None:
                self._writer.add_metadata(METADATA_NAME, metadata_record(self._provenance))
                self._writer.finish()
        finally:
            self._file.close()

    def _write(self, topic: str, drive: str, log_time_ns: int, frame: int, message: Grid | CompressedImage) -> None:
        key = (topic, drive)
        if key not in self._channels:
            schema = self._schemas[type(message)]
            self._channels[key] = self._writer.register_channel(topic, "protobuf", schema, {CHANNEL_DRIVE_KEY: drive})
        self._writer.add_message(self._channels[key], log_time_ns, message.SerializeToString(), log_time_ns, frame)

    def add_labels(self, drive: str, frame: int, timestamp_ns: int, moving: np.ndarray, static: np.ndarray) -> None:
        """The ground truth drawn like the predictions, once per frame."""
        png = encode_png(bev_image(moving, static, self.grid))
        self._write(TOPIC_LABELS_IMAGE, drive, timestamp_ns, frame, compressed_image(timestamp_ns, "bev", png, "png"))

    def add_frame(
        self,
        name: str,
        drive: str,
        frame: int,
        timestamp_ns: int,
        prob_moving: np.ndarray,
        prob_static: np.ndarray,
        threshold: float,
        front_prob: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """One checkpoint's prediction of one frame: BEV probabilities, and the image-plane ones of a front head."""
        moving, static = prob_moving >= threshold, prob_static >= threshold
        layers = {
            "moving": moving,
            "static": static,
            "moving_prob": np.round(np.clip(prob_moving, 0, 1) * 255),
            "static_prob": np.round(np.clip(prob_static, 0, 1) * 255),
        }
        grid = uint8_grid(timestamp_ns, FRAME_CAMERA, self._T_camera_grid, self.grid.cell, layers)
        self._write(bev_topic(name), drive, timestamp_ns, frame, grid)
        png = encode_png(bev_image(moving, static, self.grid))
        self._write(
            bev_image_topic(name), drive, timestamp_ns, frame, compressed_image(timestamp_ns, "bev", png, "png")
        )
        if front_prob is not None:
            front = front_view_image(front_prob[0] >= threshold, front_prob[1] >= threshold)
            message = compressed_image(timestamp_ns, FRAME_CAMERA, encode_png(front), "png")
            self._write(camera_topic(name), drive, timestamp_ns, frame, message)
