"""Frame logging of a run: every frame on the run's buses, in a file can-utils reads.

``hil run --can-log FILE`` opens one more listening socket per bus in the ``hil run``
process itself (a third node on each bus, receiving what both the drive emulator and
the controller send; no extra process to start), and writes each frame as it arrives.
The format follows the suffix: ``.log`` is candump's log format
(:class:`can.CanutilsLogWriter`, ``canplayer``/``log2asc``/Wireshark read it), ``.asc``
Vector ASCII (:class:`can.ASCWriter`). The listener threads live in the supervising
process only; the real-time loops are untouched.

Each frame is tagged with its bus: the SocketCAN interface name (``vcan0``), or
``can<i>`` for the i-th bus of another interface (a multicast group is not a name
candump or an ASC channel number can carry). In ``.asc`` the channel is the bus index
+ 1 (ASC numbers channels from 1; python-can's reader gives the index back).

Without ``hil run``, python-can's own tools join a run's loopback multicast bus through
the ``hil_udp`` interface: ``python -m can.logger -i hil_udp -c GROUP:PORT --fd``
(or ``python -m can.viewer`` with the same arguments).
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import can

from hil.core.bus import BusSpec, make_bus

log = logging.getLogger(__name__)

SUFFIXES = (".log", ".asc")


def log_channel(spec: BusSpec, index: int) -> str:
    """The channel name a frame of bus ``index`` carries in the log."""
    return spec.channel if spec.interface == "socketcan" else f"can{index}"


def make_writer(path: Path) -> can.Listener:
    """The python-can writer for ``path``'s suffix (.log candump, .asc Vector ASCII)."""
    suffix = path.suffix.lower()
    if suffix == ".log":
        return can.CanutilsLogWriter(path)
    if suffix == ".asc":
        return can.ASCWriter(path)
    raise ValueError(f"--can-log {path}: unknown suffix {suffix!r}; allowed: {SUFFIXES}")


class _Tagged(can.Listener):
    """Forwards a bus's frames to the shared writer under its channel name, serialised."""

    def __init__(self, log: FrameLog, channel: str) -> None:
        self._log = log
        self._channel = channel

    def on_message_received(self, msg: can.Message) -> None:
        self._log.write(msg, self._channel)

    def on_error(self, exc: Exception) -> None:
        self._log.errors.append(exc)


class FrameLog:
    """Listens on ``specs`` and writes every frame to ``path`` until :meth:`close`.

    Open it before the processes start (the sockets are bound once the constructor
    returns, so no frame of the run is missed) and close it after they ended.
    """

    def __init__(self, specs: Sequence[BusSpec], path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = make_writer(self.path)
        self._lock = threading.Lock()
        self._last = 0.0  # the last timestamp written
        self.counts: Counter[tuple[str, int]] = Counter()
        self.errors: list[Exception] = []
        self._buses: list[can.BusABC] = []
        self._notifiers: list[can.Notifier] = []
        self._listeners: list[_Tagged] = []
        try:
            for i, spec in enumerate(specs):
                bus = make_bus(spec)
                self._buses.append(bus)
                listener = _Tagged(self, log_channel(spec, i))
                self._listeners.append(listener)
                self._notifiers.append(can.Notifier(bus, [listener], timeout=0.1))
        except Exception:
            self.close()
            raise

    def write(self, msg: can.Message, channel: str) -> None:
        msg.channel = channel
        with self._lock:
            # datagrams of two senders can reach the listening socket out of order by a
            # µs of their receive stamps (seen in a CI run); the log stays in time order,
            # as candump's does and canplayer expects
            msg.timestamp = max(msg.timestamp, self._last)
            self._last = msg.timestamp
            self._writer.on_message_received(msg)
            self.counts[(channel, msg.arbitration_id)] += 1

    def close(self) -> Counter[tuple[str, int]]:
        """Stop listening, write what is still queued in the sockets, close the file.

        Returns the frame count per (channel, COB-ID) written.
        """
        for n in self._notifiers:
            n.stop()
        for bus, listener in zip(self._buses, self._listeners, strict=False):
            msg = bus.recv(0.0)
            while msg is not None:
                listener.on_message_received(msg)
                msg = bus.recv(0.0)
        for bus in self._buses:
            bus.shutdown()
        self._notifiers, self._buses = [], []
        self._writer.stop()
        if self.errors:
            raise RuntimeError(f"frame log {self.path}: listener failed: {self.errors[0]!r}")
        log.info("frame log %s: %d frames", self.path, sum(self.counts.values()))
        return self.counts


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a ``.log`` or ``.asc`` file, with python-can's readers."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".log":
        return list(can.CanutilsLogReader(p))
    if suffix == ".asc":
        return list(can.ASCReader(p))
    raise ValueError(f"{p}: unknown suffix {suffix!r}; allowed: {SUFFIXES}")
