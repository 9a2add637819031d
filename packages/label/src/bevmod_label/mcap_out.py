"""Writing the labels MCAP: one drive's channels into a part file, then all parts into the output.

Workers label drives in parallel, each into a part MCAP of its own (zstd
chunks, so that the parts of a large run take about the output's space, not
twice it: a depth map is 0.9 MB raw and about 40 kB compressed); the parent
copies the parts' message bytes, drive after drive, into the one zstd-chunked
output and adds the ``bevmod.dataset`` metadata record last. A part also holds
the drive's result (metadata record ``bevmod.label_part``) so a rerun can
reuse it without labelling the drive again.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bevmod_core.foxglove import protobuf_schema
from bevmod_core.labels import (
    CHANNEL_DRIVE_KEY,
    DATASET_METADATA,
    FRAME_LABELS_SCHEMA,
    RECORD_SCHEMA_NAME,
    TOPIC_BEV,
    TOPIC_CALIBRATION,
    TOPIC_DEPTH,
    TOPIC_FRONT_VIEW,
    TOPIC_IMAGE,
    TOPIC_OBJECTS,
    TOPIC_RECORDS,
    TOPIC_TF,
)
from bevmod_core.mcapcheck import metadata_record

PROTOBUF_TOPICS = {
    TOPIC_TF: FrameTransforms,
    TOPIC_CALIBRATION: CameraCalibration,
    TOPIC_IMAGE: CompressedImage,
    TOPIC_OBJECTS: SceneUpdate,
    TOPIC_BEV: Grid,
    TOPIC_FRONT_VIEW: CompressedImage,
    TOPIC_DEPTH: RawImage,
}
LIBRARY = "bevmod-label"
PART_METADATA = "bevmod.label_part"  # a part's `DriveResult`, JSON


class DriveChannels:
    """The channels of one drive on an MCAP writer; messages go in as serialized bytes."""

    def __init__(self, writer: Writer, drive: str, depth: bool = False):
        """``depth``: the drive has Velodyne scans, so it gets a ``/camera/depth`` channel."""
        self._writer = writer
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        metadata = {CHANNEL_DRIVE_KEY: drive}
        for topic, message_class in PROTOBUF_TOPICS.items():
            if topic == TOPIC_DEPTH and not depth:
                continue
            name, data = protobuf_schema(message_class)
            if name not in schema_ids:
                schema_ids[name] = writer.register_schema(name=name, encoding="protobuf", data=data)
            self._channels[topic] = writer.register_channel(topic, "protobuf", schema_ids[name], metadata)
        record_schema = writer.register_schema(
            name=RECORD_SCHEMA_NAME, encoding="jsonschema", data=json.dumps(FRAME_LABELS_SCHEMA).encode()
        )
        self._channels[TOPIC_RECORDS] = writer.register_channel(TOPIC_RECORDS, "json", record_schema, metadata)

    def write(self, topic: str, log_time_ns: int, frame: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], log_time_ns, data, log_time_ns, sequence=frame)


def open_part(stream: IO[bytes]) -> Writer:
    """A part file, chunked so the merge can stream it."""
    writer = Writer(stream, compression=CompressionType.ZSTD, chunk_size=4 << 20)
    writer.start(profile="", library=LIBRARY)
    return writer


def merge_parts(parts: Iterable[Path], output: IO[bytes], dataset: dict[str, Any], on_part: Any = None) -> None:
    """Copy every part's schemas, channels and messages into ``output`` (zstd chunks), then the metadata."""
    # enable_data_crcs: the data section's CRC also covers the message indexes and the metadata, which no chunk
    # CRC does (`bevmod info --verify` checks it; readers check the indexes against the statistics).
    writer = Writer(output, compression=CompressionType.ZSTD, chunk_size=1 << 20, enable_data_crcs=True)
    writer.start(profile="", library=LIBRARY)
    schema_ids: dict[tuple[str, str, bytes], int] = {}
    for part in parts:
        with open(part, "rb") as f:
            reader = make_reader(f)
            channel_ids: dict[int, int] = {}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.id not in channel_ids:
                    assert schema is not None  # every bevmod channel has a schema
                    key = (schema.name, schema.encoding, schema.data)
                    if key not in schema_ids:
                        schema_ids[key] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    channel_ids[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schema_ids[key], dict(channel.metadata)
                    )
                writer.add_message(
                    channel_ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence
                )
        if on_part is not None:
            on_part(part)
    writer.add_metadata(DATASET_METADATA, metadata_record(dataset))
    writer.finish()


def read_part_result(part: Path) -> dict[str, Any] | None:
    """The ``bevmod.label_part`` record of a part file, None if the part has none or cannot be read."""
    from mcap.exceptions import McapError

    try:
        with open(part, "rb") as f:
            for record in make_reader(f).iter_metadata():
                if record.name == PART_METADATA:
                    return json.loads(record.metadata["json"])
    except (OSError, McapError, ValueError, KeyError, EOFError):
        return None
    return None
