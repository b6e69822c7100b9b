"""The telemetry sink interface and the sinks that need no network.

A :class:`TelemetrySink` takes one sample at a time from a real-time loop. The contract
every implementation keeps: :meth:`TelemetrySink.publish` never blocks and never
raises on back-pressure (a sample it cannot pass on is counted as dropped, and the
sequence number still advances so the loss is visible downstream); it stamps the
sample's ``t_ns`` and ``seq`` fields (every schema of
:mod:`protocols.telemetry.schemas` has them) and serializes it before returning, so the
caller may reuse one message object per topic.

The per-cycle samples go through :meth:`TelemetrySink.publish_encoded` instead: an
:class:`EncodedSample` (:mod:`hil.core.telemetry.encode`) holds the sample already
serialized except for ``t_ns`` and ``seq``, so a sink that ships bytes (the Zenoh sink)
never builds a message object.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Protocol

from google.protobuf.message import Message

log = logging.getLogger(__name__)


class EncodedSample(Protocol):
    """A sample encoded by hand (see :mod:`hil.core.telemetry.encode`)."""

    schema: str  # full protobuf name of the message type
    message: type[Message]  # the message class the bytes decode to

    def finish(self, t_ns: int, seq: int) -> tuple[bytes | bytearray, int, int]:
        """Stamp ``t_ns`` and ``seq``; the serialized sample is ``buf[start:end]``. When
        ``start`` > 0, ``buf`` is a bytearray whose bytes before ``start`` are free (room
        for a frame header)."""
        ...


class TelemetrySink(ABC):
    """Where a process sends its telemetry samples (real-time safe ``publish``)."""

    def __init__(self) -> None:
        self._seq: dict[str, int] = {}
        self._dropped: dict[str, int] = {}

    def _stamp(self, topic: str, sample: Message, t_ns: int) -> int:
        """Assign the next sequence number of ``topic`` and set ``t_ns``/``seq``."""
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        sample.t_ns = t_ns  # type: ignore[attr-defined]
        sample.seq = seq  # type: ignore[attr-defined]
        return seq

    @abstractmethod
    def publish(self, topic: str, sample: Message, t_ns: int) -> None:
        """Send ``sample`` (a telemetry message) on ``topic`` with cycle time ``t_ns``.

        Real-time safe: never blocks, never waits for the network.
        """

    def publish_encoded(self, topic: str, sample: EncodedSample, t_ns: int) -> None:
        """Send a hand-encoded sample (same contract as :meth:`publish`).

        This default decodes the bytes into a message and calls :meth:`publish`, so every
        sink takes encoded samples; sinks that ship bytes override it.
        """
        seq = self._seq.get(topic, 0)  # the number publish() will stamp
        buf, start, end = sample.finish(t_ns, seq)
        msg = sample.message()
        msg.ParseFromString(bytes(buf[start:end]))
        self.publish(topic, msg, t_ns)

    def skip(self, topic: str) -> int:
        """Consume the next sequence number of ``topic`` without sending anything.

        For loss injection (telemetry fault campaigns, tests): downstream sees exactly
        one missing sample, and it is counted as dropped at the source.
        """
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._dropped[topic] = self._dropped.get(topic, 0) + 1
        return seq

    def close(self) -> None:  # noqa: B027 - sinks without resources need no close
        """Flush what is pending and release resources; publish is invalid afterwards."""

    def published(self) -> dict[str, int]:
        """Samples published so far per topic (the next sequence number of each)."""
        return dict(self._seq)

    def dropped(self) -> dict[str, int]:
        """Samples this sink could not pass on, per topic (counted, never silent)."""
        return dict(self._dropped)

    def __enter__(self) -> TelemetrySink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NullSink(TelemetrySink):
    """Discards everything (the default when telemetry is off); counts sequence only."""

    def publish(self, topic: str, sample: Message, t_ns: int) -> None:
        self._seq[topic] = self._seq.get(topic, 0) + 1

    def publish_encoded(self, topic: str, sample: EncodedSample, t_ns: int) -> None:
        self._seq[topic] = self._seq.get(topic, 0) + 1


@dataclass
class Recorded:
    """One sample kept by :class:`MemorySink`."""

    t_ns: int
    seq: int
    sample: Message = field(repr=False)


class MemorySink(TelemetrySink):
    """Keeps a copy of every sample, per topic, for tests and in-process analysis."""

    def __init__(self) -> None:
        super().__init__()
        self.samples: dict[str, list[Recorded]] = {}

    def publish(self, topic: str, sample: Message, t_ns: int) -> None:
        seq = self._stamp(topic, sample, t_ns)
        copy = type(sample)()
        copy.CopyFrom(sample)
        self.samples.setdefault(topic, []).append(Recorded(t_ns, seq, copy))

    def messages(self, topic: str) -> list[Message]:
        """The samples of ``topic`` in publish order (empty if none)."""
        return [r.sample for r in self.samples.get(topic, [])]
