"""Telemetry schemas: protobuf messages for Zenoh and MCAP (see :mod:`.schemas`)."""

from protocols.telemetry.schemas import (
    EVENT_KIND,
    FILE_DESCRIPTOR_SET,
    Batch,
    ControllerSample,
    DriveState,
    EndOfStream,
    Event,
    PlantTruth,
    RecorderStats,
    TimingSample,
    TopicStats,
    full_name,
    message_class,
)

__all__ = [
    "EVENT_KIND",
    "FILE_DESCRIPTOR_SET",
    "Batch",
    "ControllerSample",
    "DriveState",
    "EndOfStream",
    "Event",
    "PlantTruth",
    "RecorderStats",
    "TimingSample",
    "TopicStats",
    "full_name",
    "message_class",
]
