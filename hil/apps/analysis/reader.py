"""Reading telemetry recordings (MCAP) back, complete or cut short, and repairing them.

One reader for both cases: ``mcap.stream_reader.StreamReader`` walks the records in
file order, so a file whose writer was SIGKILLed (no summary, a last chunk cut in the
middle) yields every record up to the last complete chunk; what stops it is reported
in :attr:`Recording.truncated`, never hidden. Samples are decoded with the schemas of
:mod:`protocols.telemetry.schemas` (the recorder writes no other).
"""

from __future__ import annotations

import json
import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from protocols.telemetry.schemas import message_class

log = logging.getLogger(__name__)

try:  # zstandard is what the mcap package uses for zstd chunks
    from zstandard import ZstdError as _ZstdError
except ImportError:  # pragma: no cover - mcap requires it for zstd files
    _ZstdError = ValueError  # type: ignore[misc,assignment]

# What a file cut short raises from inside StreamReader.
_TRUNCATION_ERRORS = (McapError, struct.error, EOFError, ValueError, _ZstdError)
# Every MCAP file starts with these 8 bytes (the recorder writes them when it opens the
# file), so a file without them was never a recording, cut short or not.
MCAP_MAGIC = b"\x89MCAP0\r\n"


class NotMcapError(ValueError):
    """A file that is not an MCAP recording (names the file and what it starts with)."""


def check_mcap(path: str) -> None:
    """Raise :class:`NotMcapError` unless ``path`` starts with the MCAP magic; an
    ``OSError`` if it cannot be read. A recording cut short keeps its magic, so this
    tells a foreign file from a truncated one before anything is read or written."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        what = "an empty file" if not head else f"a file starting with {head!r}"
        raise NotMcapError(
            f"{path}: not an MCAP recording ({what}; an MCAP file starts with "
            f"{MCAP_MAGIC!r}): give a run.mcap written by `hil run` or `hil record`"
        )


@dataclass
class Sample:
    """One recorded message, decoded."""

    log_time: int
    sequence: int
    msg: Any


@dataclass
class Recording:
    """Everything read from one MCAP file."""

    path: str
    topics: dict[str, list[Sample]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    # topic -> publishers of its channels (the recorder writes one channel per publisher
    # of a topic, metadata "publisher"; their samples are merged here in file order)
    publishers: dict[str, list[str]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: str | None = None  # why reading stopped early, None if the file is whole

    def messages(self, topic: str) -> list[Any]:
        """Decoded messages of ``topic`` in file order (empty list if the topic is absent)."""
        return [s.msg for s in self.topics.get(topic, [])]

    def count(self, topic: str) -> int:
        return len(self.topics.get(topic, []))

    def report(self) -> dict[str, Any] | None:
        """The recorder's final report, if the file has one."""
        meta = self.metadata.get("recorder_report")
        return None if meta is None else json.loads(meta["report"])

    def config(self) -> dict[str, Any]:
        """The run configuration recorded as metadata (empty if none)."""
        text = self.metadata.get("run", {}).get("config")
        return {} if not text else json.loads(text)


def iter_records(path: str) -> Iterator[Any]:
    """MCAP records in file order; stops at a truncation (see :func:`read_records`)."""
    with open(path, "rb") as f:
        yield from StreamReader(f, skip_magic=False).records


def read_records(path: str) -> tuple[list[Any], str | None]:
    """All readable records of ``path`` and the reason reading stopped early, if any;
    :class:`NotMcapError` if ``path`` is no MCAP file at all (:func:`check_mcap`)."""
    check_mcap(path)
    out: list[Any] = []
    reason: str | None = None
    try:
        for r in iter_records(path):
            out.append(r)
    except _TRUNCATION_ERRORS as e:
        reason = f"{type(e).__name__}: {e}"
        log.warning("%s is truncated after %d records (%s)", path, len(out), reason)
    return out, reason


def read_recording(path: str, topics: set[str] | None = None) -> Recording:
    """Decode ``path`` (all topics, or only ``topics``)."""
    records, reason = read_records(path)
    rec = Recording(path=path, truncated=reason)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, Any]] = {}
    for r in records:
        if isinstance(r, Schema):
            schemas[r.id] = r.name
        elif isinstance(r, Channel):
            name = schemas.get(r.schema_id, "")
            rec.schemas[r.topic] = name
            pubs = rec.publishers.setdefault(r.topic, [])
            pub = r.metadata.get("publisher", "")
            if pub not in pubs:
                pubs.append(pub)
            channels[r.id] = (r.topic, message_class(name))
        elif isinstance(r, Message):
            topic, cls = channels[r.channel_id]
            if topics is not None and topic not in topics:
                continue
            msg = cls()
            msg.ParseFromString(r.data)
            rec.topics.setdefault(topic, []).append(Sample(r.log_time, r.sequence, msg))
        elif isinstance(r, Metadata):
            rec.metadata[r.name] = dict(r.metadata)
    return rec


def field_array(samples: list[Any], name: str) -> np.ndarray:
    """Stack field ``name`` of decoded messages: (N,) for scalars, (N, n) for repeated."""
    if not samples:
        return np.zeros((0,))
    first = getattr(samples[0], name)
    if isinstance(first, int | float | bool):
        return np.array([getattr(m, name) for m in samples])
    return np.array([list(getattr(m, name)) for m in samples], dtype=float)


@dataclass
class RecoverResult:
    """What :func:`recover` copied."""

    messages: int
    channels: int
    metadata: int
    truncated: str | None


def recover(src: str, dst: str) -> RecoverResult:
    """Rewrite the readable part of ``src`` (e.g. after a SIGKILL) as a valid MCAP file.
    A ``src`` that is no MCAP file raises :class:`NotMcapError` before ``dst`` is opened."""
    records, reason = read_records(src)
    n_msg = n_ch = n_meta = 0
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="protobuf", library="pkm-hil recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for r in records:
            if isinstance(r, Schema):
                if r.id not in schema_ids:
                    schema_ids[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel):
                if r.id not in channel_ids:
                    channel_ids[r.id] = w.register_channel(
                        r.topic, r.message_encoding, schema_ids.get(r.schema_id, 0), r.metadata
                    )
                    n_ch += 1
            elif isinstance(r, Message):
                w.add_message(
                    channel_ids[r.channel_id],
                    log_time=r.log_time,
                    data=r.data,
                    publish_time=r.publish_time,
                    sequence=r.sequence,
                )
                n_msg += 1
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
                n_meta += 1
            elif isinstance(r, Attachment):
                w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
        w.add_metadata(
            "recovered",
            {"source": src, "messages": str(n_msg), "truncated": reason or "no"},
        )
        w.finish()
    return RecoverResult(n_msg, n_ch, n_meta, reason)
