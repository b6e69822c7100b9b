"""Telemetry publishing: the ``TelemetrySink`` interface and its implementations.

``NullSink`` (off), ``MemorySink`` (tests, in-process analysis) and ``ZenohSink``
(``hil/<run_id>/<topic>`` over Zenoh, batched, never blocking). Topic names used by the
project: ``controller``, ``timing``, ``drive/<node>``, ``truth``, ``events``.
"""

from hil.core.telemetry.sink import MemorySink, NullSink, Recorded, TelemetrySink
from hil.core.telemetry.zenoh_config import DEFAULT_ENDPOINT, ZenohOptions, key_expr
from hil.core.telemetry.zenoh_sink import ZenohSink

__all__ = [
    "DEFAULT_ENDPOINT",
    "MemorySink",
    "NullSink",
    "Recorded",
    "TelemetrySink",
    "ZenohOptions",
    "ZenohSink",
    "key_expr",
]
