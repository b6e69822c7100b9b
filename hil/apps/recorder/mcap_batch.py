"""An MCAP writer that adds a whole batch of one channel's messages in one call.

``mcap.writer.Writer.add_message`` builds a ``Message`` record object and does a dozen
Python calls per message (statistics, chunk builder, five separate ``struct.pack``
writes); at 18 000 samples/s that was most of the recorder's CPU. :meth:`BatchWriter.add_batch`
packs each message's record header with one ``struct.pack``, joins the batch into one
write into the current chunk and updates the writer's statistics and message index once
per batch. The bytes written are the same as ``add_message`` would write for the same
messages in the same order (a unit test compares the files); chunks close at the first
batch boundary past ``chunk_size`` instead of the first message.

It reaches into the writer's private state (``mcap`` 1.x names it ``_Writer__...``);
where that state is not there (another ``mcap`` version) it falls back to
``add_message`` per message and says so once.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Sequence

from mcap.records import MessageIndex
from mcap.writer import Writer

log = logging.getLogger(__name__)

_U32 = 0xFFFFFFFF
# Message record: opcode 0x05, u64 record length, u16 channel, u32 sequence,
# u64 log time, u64 publish time, then the data (MCAP specification, "Message").
_MSG = struct.Struct("<BQHIQQ")
_MSG_FIXED = 22  # record length without the data
_warned = False


class BatchWriter(Writer):
    """``mcap.writer.Writer`` plus :meth:`add_batch`."""

    def add_batch(
        self,
        channel_id: int,
        log_times: Sequence[int],
        sequences: Sequence[int],
        datas: Sequence[bytes],
    ) -> None:
        """Add one message per entry; log time = publish time, sequence taken mod 2**32."""
        n = len(datas)
        if n == 0:
            return
        try:
            cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
            stats = self._Writer__statistics  # type: ignore[attr-defined]
            finalize = self._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
        except AttributeError:
            self._fallback(channel_id, log_times, sequences, datas, warn=True)
            return
        if cb is None:  # an unchunked writer: nothing to batch into
            self._fallback(channel_id, log_times, sequences, datas, warn=False)
            return
        rw = cb.record_writer
        off = rw.count
        pack = _MSG.pack
        parts: list[bytes] = []
        index: list[tuple[int, int]] = []
        for t, s, d in zip(log_times, sequences, datas, strict=True):
            parts.append(pack(5, _MSG_FIXED + len(d), channel_id, s & _U32, t, t))
            parts.append(d)
            index.append((t, off))
            off += _MSG.size + len(d)
        rw.write(b"".join(parts))
        t_min = min(log_times)
        t_max = max(log_times)
        cb.message_start_time = t_min if cb.num_messages == 0 else min(cb.message_start_time, t_min)
        cb.message_end_time = max(cb.message_end_time, t_max)
        mi = cb.message_indices.get(channel_id)
        if mi is None:
            mi = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        mi.records.extend(index)
        cb.num_messages += n
        if stats.message_count == 0:
            stats.message_start_time = t_min
        else:
            stats.message_start_time = min(stats.message_start_time, t_min)
        stats.message_end_time = max(stats.message_end_time, t_max)
        stats.channel_message_counts[channel_id] += n
        stats.message_count += n
        finalize()

    def _fallback(
        self,
        channel_id: int,
        log_times: Sequence[int],
        sequences: Sequence[int],
        datas: Sequence[bytes],
        warn: bool,
    ) -> None:
        global _warned
        if warn and not _warned:
            _warned = True
            log.warning(
                "this mcap version has no chunk builder state where mcap 1.x keeps it: "
                "writing message by message (slower)"
            )
        for t, s, d in zip(log_times, sequences, datas, strict=True):
            self.add_message(channel_id, log_time=t, data=d, publish_time=t, sequence=s & _U32)
