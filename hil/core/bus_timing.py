"""A CAN bus with the timing of a real one: transmission time and arbitration order.

vcan, ``virtual`` and ``udp_multicast`` deliver a frame as soon as it is sent, however
loaded the bus would be (docs/design.md §1.6). :class:`TimedMedium` is one shared bus in one
process; :meth:`TimedMedium.attach` gives each node a python-can :class:`TimedBus`.
A sent frame waits until the bus is idle, then takes part in arbitration against
every frame pending at that instant (the lowest identifier wins; for equal 11-bit
bases a standard frame wins over an extended one), occupies the bus for
:func:`protocols.busload.frame_time` at the configured bit rates (worst-case
stuffing, CAN FD data phase at the data rate when the frame has BRS), and is
delivered to every other node at the end of its transmission, with that instant as
its timestamp. A node does not receive its own frames. No error frames, no
retransmission, no bus-off: the bus is error-free.

The clock is injectable (default :func:`time.monotonic`): tests pass a manual clock
and get exact, repeatable timestamps.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from protocols.busload import frame_time

log = logging.getLogger(__name__)


def arbitration_key(msg: can.Message) -> tuple[int, int, int]:
    """Sort key of arbitration: 11-bit base id, then standard before extended (IDE
    recessive), then the 18-bit extension (lower wins)."""
    if msg.is_extended_id:
        return (msg.arbitration_id >> 18, 1, msg.arbitration_id & 0x3FFFF)
    return (msg.arbitration_id, 0, 0)


@dataclass(order=True)
class _Pending:
    ready: float
    seq: int
    msg: can.Message = field(compare=False)
    sender: int = field(compare=False)


class TimedMedium:
    """One CAN bus shared by the :class:`TimedBus` nodes attached to it.

    Args:
        nominal: nominal (arbitration) bit rate, bit/s.
        data: CAN FD data-phase bit rate, bit/s.
        clock: seconds, monotonic; the time frames are sent at and delivered by.
    """

    def __init__(
        self,
        nominal: float = 1e6,
        data: float = 5e6,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if nominal <= 0 or data <= 0:
            raise ValueError(f"bit rates must be > 0 (nominal {nominal}, data {data})")
        self.nominal = nominal
        self.data = data
        self.clock = clock
        self._cond = threading.Condition()
        self._pending: list[_Pending] = []  # heap by ready time
        self._seq = itertools.count()
        self._free_at = float("-inf")  # when the current transmission ends
        self._queues: dict[int, deque[can.Message]] = {}
        self._ids = itertools.count()
        self.busy_time = 0.0  # s of bus time used so far
        self.frames = 0

    def attach(self, **kwargs: Any) -> TimedBus:
        """A new node on this bus (kwargs go to :class:`can.BusABC`, e.g. can_filters)."""
        return TimedBus(self, **kwargs)

    def _register(self) -> int:
        with self._cond:
            node = next(self._ids)
            self._queues[node] = deque()
            return node

    def _unregister(self, node: int) -> None:
        with self._cond:
            self._queues.pop(node, None)

    def duration(self, msg: can.Message) -> float:
        """Seconds ``msg`` occupies this bus."""
        return frame_time(len(msg.data), msg.is_fd, self.nominal, self.data, msg.bitrate_switch)

    def submit(self, node: int, msg: can.Message) -> None:
        if not msg.is_fd and len(msg.data) > 8:
            raise can.CanOperationError(f"a classic frame carries 8 bytes, not {len(msg.data)}")
        with self._cond:
            heapq.heappush(self._pending, _Pending(self.clock(), next(self._seq), msg, node))
            self._cond.notify_all()

    def _advance(self, now: float) -> float | None:
        """Run every transmission that ends by ``now``; returns when the next one ends
        (None: nothing pending). Caller holds the lock."""
        while self._pending:
            start = max(self._free_at, self._pending[0].ready)
            # arbitration among every frame ready when the bus becomes idle
            ready = [p for p in self._pending if p.ready <= start]
            winner = min(ready, key=lambda p: (arbitration_key(p.msg), p.seq))
            end = start + self.duration(winner.msg)
            if end > now:
                return end
            self._pending.remove(winner)
            heapq.heapify(self._pending)
            self._free_at = end
            self.busy_time += end - start
            self.frames += 1
            for node, q in self._queues.items():
                if node != winner.sender:
                    q.append(_delivered(winner.msg, end))
        return None

    def receive(self, node: int, timeout: float | None) -> can.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                next_end = self._advance(self.clock())
                q = self._queues.get(node)
                if q is None:
                    raise can.CanOperationError("receive on a TimedBus that was shut down")
                if q:
                    return q.popleft()
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                wait = left
                if next_end is not None:
                    gap = max(next_end - self.clock(), 1e-6)
                    wait = gap if wait is None else min(wait, gap)
                self._cond.wait(wait)


def _delivered(msg: can.Message, t: float) -> can.Message:
    return can.Message(
        timestamp=t,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        dlc=msg.dlc,
        data=bytes(msg.data),
        is_rx=True,
    )


class TimedBus(can.BusABC):
    """One node of a :class:`TimedMedium` (python-can bus; CAN FD capable)."""

    def __init__(self, medium: TimedMedium, channel: str = "timed", **kwargs: Any) -> None:
        super().__init__(channel, **kwargs)
        self.medium = medium
        self.channel_info = f"timed CAN bus {medium.nominal:g}/{medium.data:g} bit/s"
        self._can_protocol = can.CanProtocol.CAN_FD
        self._node = medium._register()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.medium.submit(self._node, msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.medium.receive(self._node, timeout), False

    def shutdown(self) -> None:
        self.medium._unregister(self._node)
        super().shutdown()
