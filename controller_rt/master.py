"""The CANopen master: NMT, SDO client, SYNC production and the PDO exchange.

:class:`MasterCore` is the pure protocol core (like the drive side's ``DriveGroup``):
frames in as ``(bus index, can_id, data, timestamp)``, frames out as ``(bus index,
can_id, data)``. It decodes TPDOs into the feedback arrays (docs/design.md §1.4, §11),
encodes SYNC, RPDOs, NMT and the master's heartbeat (§1.2, §1.5), and keeps track of
the nodes' boot-ups, heartbeats and SDO replies; it holds no bus object and reads no
clock. Drive units are converted to SI there, with the encoder resolution (2^20
counts/rev), the mechanism's k_α and the rated torque read from each drive over SDO
(0x6076).

:class:`Master` is the I/O edge around it, and the only code that touches the buses on
the controller side: it sends and receives through one frame port per bus
(:func:`hil.core.transport.port.open_port`, docs/design.md §10), sends the frames of one
call (a bus's RPDOs, SYNC on every bus) as one burst per bus, polls for a reply that is
due for a short window (``reply_spin``) before it sleeps, and keeps the wall-clock timer
of the master's heartbeat. It is single-threaded: every wait is a receive with a
deadline, never a sleep. Any wait first flushes a burst left open
(:meth:`Master.begin_burst`), so nothing is held back while the master waits.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import can
import numpy as np

from hil.core.transport.port import SpinGate, open_port, wait_any
from protocols import canopen as co
from protocols import sdo
from protocols.cia402 import Mode, State, state_from_statusword
from protocols.drive_od import MAPPABLE_TYPES, default_maps, rpdo1_for_mode
from protocols.od import AbortCode, DataType, pack_value, unpack_value
from protocols.pdo import PdoMap
from protocols.units import COUNTS_PER_REV, permille_from_torque, torque_from_permille

log = logging.getLogger(__name__)


class MasterError(RuntimeError):
    """A drive did not answer as the protocol requires."""


class SdoError(MasterError):
    def __init__(self, node: int, index: int, sub: int, code: int) -> None:
        self.code = code
        try:
            name = AbortCode(code).name
        except ValueError:
            name = "unknown"
        super().__init__(
            f"node {node}: SDO 0x{index:04X}:{sub:02X} aborted with 0x{code:08X} ({name})"
        )


@dataclass
class Feedback:
    """The latest TPDO content of every axis, in SI units and raw words. ``fresh[a]`` is
    True once every TPDO of axis ``a`` answering the last SYNC has arrived; an axis that
    is not fresh still holds the values of the last TPDOs it did send (stale)."""

    q: np.ndarray
    qdot: np.ndarray
    torque: np.ndarray
    statusword: np.ndarray
    fresh: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> Feedback:
        return cls(
            np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n, bool)
        )


@dataclass
class MasterCounters:
    emcy: list[tuple[int, int, int]] = field(default_factory=list)  # (cycle, node, code)
    unexpected_frames: int = 0
    pdo_length_errors: int = 0


OutFrame = tuple[int, int, bytes]
"""A frame to send: (bus index, COB-ID, data)."""


class Rx(Enum):
    """What :meth:`MasterCore.receive` made of one frame."""

    TPDO = "tpdo"  # decoded into the feedback
    BOOTUP = "bootup"  # a node's boot-up message (heartbeat with state 0)
    HEARTBEAT = "heartbeat"  # a node's heartbeat (state recorded)
    SDO_REPLY = "sdo_reply"  # the answer to the pending SDO request
    SDO_OTHER = "sdo_other"  # from the requested node, for another object: ignored
    EMCY = "emcy"  # recorded in the counters
    ECHO = "echo"  # a frame this master sends itself, heard back
    BAD_LENGTH = "bad_length"  # a TPDO of the wrong length: counted, dropped
    UNEXPECTED = "unexpected"  # counted


class MasterCore:
    """The master's protocol state for the drives ``bus_nodes[b]`` on bus ``b`` (pure).

    Args:
        bus_nodes: node ids per bus.
        k_alpha: transmission ratio of each axis (m of joint per rad of motor), in the
            order of the nodes.
        fd: CAN FD PDO maps (one TPDO) or classic CAN (several).
        master_node: the master's own node id (its heartbeat COB-ID).
        mode: the CiA 402 mode of operation (docs/design.md §1.7): RPDO1 carries the
            target torque (CST, N·m -> per mille), position (CSP, m -> increments) or
            velocity (CSV, m/s -> increments/s).

    Raises:
        ValueError: ``k_alpha`` does not have one value per node.
    """

    def __init__(
        self,
        bus_nodes: Sequence[Sequence[int]],
        k_alpha: Sequence[float] | np.ndarray,
        fd: bool = True,
        master_node: int = 127,
        mode: int = Mode.CST,
    ) -> None:
        self.bus_nodes = [list(g) for g in bus_nodes]
        self.nodes = [n for g in bus_nodes for n in g]
        if len(k_alpha) != len(self.nodes):
            raise ValueError(f"{len(k_alpha)} k_alpha values for {len(self.nodes)} drives")
        self.fd = fd
        self.master_node = master_node
        self.axis_of = {n: i for i, n in enumerate(self.nodes)}
        self.bus_of = {n: b for b, g in enumerate(self.bus_nodes) for n in g}
        self.counts_per_m = np.array([k * COUNTS_PER_REV / (2 * math.pi) for k in k_alpha])
        self.rated_torque = np.ones(len(self.nodes))  # N·m, read from 0x6076
        self.max_torque = np.full(len(self.nodes), np.inf)  # N·m, read from 0x6072
        self.rpdo_map, self.tpdo_maps = default_maps(fd)
        self.mode = Mode(mode)
        # CSP / CSV: SI -> increments (/s) per axis; None in CST (per mille of 0x6076)
        self._setpoint_scale: np.ndarray | None = None
        if self.mode is not Mode.CST:
            self.rpdo_map = PdoMap(rpdo1_for_mode(self.mode), MAPPABLE_TYPES)
            self._setpoint_scale = self.counts_per_m.copy()
        self.fb = Feedback.zeros(len(self.nodes))
        self._own = {co.SYNC_ID, co.NMT_ID, co.heartbeat_id(master_node)}
        for n in self.nodes:
            self._own |= {co.rpdo_id(1, n), co.sdo_rx_id(n)}
        self._build_layouts()
        self.counters = MasterCounters()
        self.cycle = 0  # RPDO sets sent
        self.sync_counter = 0
        self.booted: set[int] = set()  # nodes whose boot-up was heard
        # node -> (timestamp, NMT state) of its last heartbeat
        self.heartbeats: dict[int, tuple[float, co.NmtState]] = {}
        self._sdo_pending: tuple[int, int, int] | None = None  # (node, index, sub)
        self.sdo_reply: sdo.SdoFrame | None = None

    def _build_layouts(self) -> None:
        """Precompute what the cyclic frames need, so that decoding a TPDO or encoding
        the RPDOs allocates nothing beyond the unpacked tuple and the frames themselves.

        Per TPDO COB-ID: (axis, bit of this TPDO in the axis's mask, the map's
        ``decode``, its size, and per unpacked value what it is: 0 statusword,
        1 position, 2 velocity, 3 torque, -1 not used). The feedback arrays are written
        through their memoryviews (a memoryview item store costs a fraction of a numpy
        scalar store); which TPDOs of SYNC_k arrived is an int mask per axis and a count
        of the ones outstanding.
        """
        kinds = {0x6041: 0, 0x6064: 1, 0x606C: 2, 0x6077: 3}
        self._tpdo_of: dict[int, tuple[int, int, Any, int, tuple[tuple[int, int], ...]]] = {}
        for n in self.nodes:
            for i, tpdo in enumerate(self.tpdo_maps):
                fields = tuple(
                    (pos, kinds.get(idx, -1)) for pos, (idx, _) in enumerate(tpdo.objects)
                )
                used = tuple(f for f in fields if f[1] >= 0)
                self._tpdo_of[co.tpdo_id(i + 1, n)] = (
                    self.axis_of[n],
                    1 << i,
                    tpdo.decode,
                    tpdo.size,
                    used,
                )
        na = len(self.nodes)
        self._full_mask = (1 << len(self.tpdo_maps)) - 1
        self._mask = [0] * na
        self._outstanding = 0  # TPDOs of the last SYNC not yet received
        fb = self.fb
        self._mv = (fb.statusword.data, fb.q.data, fb.qdot.data, fb.torque.data)
        self._fresh_mv = fb.fresh.data
        self._cpm = [float(c) for c in self.counts_per_m]
        self._rated_mv = self.rated_torque.data
        # RPDO_k: (bus, COB-ID, axis) per drive, and the per-mille buffer
        self._rpdo_out = [(self.bus_of[n], co.rpdo_id(1, n), self.axis_of[n]) for n in self.nodes]
        self._pm = np.zeros(na)
        # the 240 SYNC payloads' frame lists, one per counter value
        self._sync_out: dict[int, list[OutFrame]] = {}
        # the 402 state of every axis, updated when its statusword changes
        self._state_of: dict[int, State] = {}
        self.state_list = [self._state(0)] * na
        self._sw = [0] * na

    def _state(self, word: int) -> State:
        st = self._state_of.get(word)
        if st is None:
            st = self._state_of[word] = state_from_statusword(word)
        return st

    # -- frames in -----------------------------------------------------------------
    def receive(self, bus_index: int, can_id: int, data: bytes, timestamp: float) -> Rx:
        """Take one received frame into the protocol state; returns what it was."""
        hit = self._tpdo_of.get(can_id)
        if hit is not None:
            axis, bit, decode, size, used = hit
            if len(data) != size:  # what decode() would refuse, without the raise
                self.counters.pdo_length_errors += 1
                return Rx.BAD_LENGTH
            values = decode(data)
            sw_mv, q_mv, qd_mv, tq_mv = self._mv
            for pos, kind in used:
                v = values[pos]
                if kind == 1:
                    q_mv[axis] = v / self._cpm[axis]
                elif kind == 2:
                    qd_mv[axis] = v / self._cpm[axis]
                elif kind == 0:
                    sw_mv[axis] = v
                    if v != self._sw[axis]:
                        self._sw[axis] = v
                        self.state_list[axis] = self._state(v)
                else:
                    tq_mv[axis] = torque_from_permille(v, self._rated_mv[axis])
            mask = self._mask[axis]
            if not mask & bit:
                mask |= bit
                self._mask[axis] = mask
                self._outstanding -= 1
                if mask == self._full_mask:
                    self._fresh_mv[axis] = True
            return Rx.TPDO
        fn, node = co.split_cob_id(can_id)
        if fn is co.Function.EMCY and node in self.axis_of:
            e = co.decode_emcy(data)
            self.counters.emcy.append((self.cycle, node, e.code))
            log.warning("node %d: EMCY 0x%04X at cycle %d", node, e.code, self.cycle)
            return Rx.EMCY
        if can_id in self._own:
            return Rx.ECHO
        if fn is co.Function.HEARTBEAT:
            if node not in self.axis_of:
                return Rx.ECHO  # another master's or node's heartbeat: not ours to judge
            if data[:1] == b"\x00":
                self.booted.add(node)
                return Rx.BOOTUP
            try:
                self.heartbeats[node] = (timestamp, co.decode_heartbeat(data))
            except ValueError as exc:
                log.debug("node %d: %s", node, exc)
                self.counters.unexpected_frames += 1
                return Rx.UNEXPECTED
            return Rx.HEARTBEAT
        pending = self._sdo_pending
        if pending is not None and can_id == co.sdo_tx_id(pending[0]):
            resp = sdo.decode_response(data)
            if (resp.index, resp.subindex) != pending[1:]:
                return Rx.SDO_OTHER
            self.sdo_reply = resp
            self._sdo_pending = None
            return Rx.SDO_REPLY
        self.counters.unexpected_frames += 1
        return Rx.UNEXPECTED

    @property
    def complete(self) -> bool:
        """True once every TPDO answering the last SYNC has arrived."""
        return self._outstanding <= 0

    def missing_nodes(self) -> list[int]:
        """Nodes with a TPDO still missing for the last SYNC."""
        full, mask = self._full_mask, self._mask
        return [n for n in self.nodes if mask[self.axis_of[n]] != full]

    def states(self) -> list[State]:
        """The 402 state of every axis, from its last statusword (a new list; the live,
        allocation-free one is :attr:`state_list`, updated as TPDOs arrive)."""
        self._sync_states()
        return list(self.state_list)

    def _sync_states(self) -> None:
        """Follow statuswords written into ``fb.statusword`` by hand (tests, tools)."""
        for a, w in enumerate(self.fb.statusword.tolist()):
            if w != self._sw[a]:
                self._sw[a] = w
                self.state_list[a] = self._state(w)

    # -- frames out ----------------------------------------------------------------
    def sync_frames(self) -> list[OutFrame]:
        """SYNC_k on every bus (with the 1..240 counter); the feedback turns stale until
        the TPDOs answering it arrive."""
        c = self.sync_counter = co.next_sync_counter(self.sync_counter)
        frames = self._sync_out.get(c)
        if frames is None:
            payload = co.encode_sync(c)
            frames = [(b, co.SYNC_ID, payload) for b in range(len(self.bus_nodes))]
            self._sync_out[c] = frames
        mask = self._mask
        for a in range(len(mask)):
            mask[a] = 0
        self._outstanding = len(mask) * len(self.tpdo_maps)
        self.fb.fresh.fill(False)
        return frames

    def torque_permille(self, torques: np.ndarray) -> np.ndarray:
        return np.clip(
            np.rint(permille_from_torque(torques, self.rated_torque)), -32768, 32767
        ).astype(int)

    def rpdo_frames(self, controlwords: Sequence[int], torques: np.ndarray) -> list[OutFrame]:
        """RPDO_k of every drive: controlword and target torque (N·m -> per mille,
        rounded to nearest even and saturated to int16 as :meth:`torque_permille`); in
        CSP / CSV ``torques`` are the target positions (m) / velocities (m/s), sent in
        increments (/s) rounded and saturated to int32."""
        pm = self._pm
        scale = self._setpoint_scale
        if scale is not None:
            np.multiply(torques, scale, out=pm)
            np.rint(pm, out=pm)
            np.clip(pm, -(1 << 31), (1 << 31) - 1, out=pm)
            enc = self.rpdo_map.encode
            pml = pm.tolist()
            out = [(b, cob, enc(controlwords[a], int(pml[a]))) for b, cob, a in self._rpdo_out]
            self.cycle += 1
            return out
        np.divide(torques, self.rated_torque, out=pm)  # permille_from_torque, in place
        pm *= 1e3
        np.rint(pm, out=pm)
        np.clip(pm, -32768, 32767, out=pm)
        pml = pm.tolist()
        enc = self.rpdo_map.encode
        out = [(b, cob, enc(controlwords[a], int(pml[a]))) for b, cob, a in self._rpdo_out]
        self.cycle += 1
        return out

    def nmt_frames(self, command: co.NmtCommand, node: int = 0) -> list[OutFrame]:
        """The NMT command on every bus that carries ``node`` (0: all nodes, all buses)."""
        return [
            (b, co.NMT_ID, co.encode_nmt(command, node))
            for b in range(len(self.bus_nodes))
            if node == 0 or node in self.bus_nodes[b]
        ]

    def heartbeat_frames(self) -> list[OutFrame]:
        """The master's heartbeat (Operational) on every bus (docs/design.md §1.5)."""
        payload = co.encode_heartbeat(co.NmtState.OPERATIONAL)
        hb = co.heartbeat_id(self.master_node)
        return [(b, hb, payload) for b in range(len(self.bus_nodes))]

    def sdo_request(self, node: int, request: bytes, index: int, sub: int) -> OutFrame:
        """The SDO request frame to ``node``; its reply for ``index:sub`` will be kept in
        :attr:`sdo_reply` (cleared now)."""
        self._sdo_pending = (node, index, sub)
        self.sdo_reply = None
        return (self.bus_of[node], co.sdo_rx_id(node), request)


class Master:
    """CANopen master for the drives ``bus_nodes[b]`` on ``buses[b]``: the I/O edge around
    a :class:`MasterCore` (``self.core``).

    ``reply_spin`` (s): how long a wait for a reply that is due (the TPDOs after SYNC)
    busy-polls before it sleeps; a sleeping receiver wakes tens of µs late. No spin while
    the machine is oversubscribed (:class:`hil.core.transport.port.SpinGate`).
    """

    def __init__(
        self,
        buses: Sequence[can.BusABC],
        bus_nodes: Sequence[Sequence[int]],
        k_alpha: Sequence[float] | np.ndarray,
        fd: bool = True,
        master_node: int = 127,
        reply_timeout: float = 2.0,
        heartbeat_period: float = 0.1,
        reply_spin: float = 150e-6,
        busy_poll: str = "auto",
        mode: int = Mode.CST,
    ) -> None:
        self.core = MasterCore(bus_nodes, k_alpha, fd, master_node, mode)
        self.buses = list(buses)
        if len(self.buses) != len(self.core.bus_nodes):
            raise ValueError(f"{len(self.buses)} buses for {len(self.core.bus_nodes)} node groups")
        if not 0.0 <= reply_spin < 1.0:
            raise ValueError(f"reply_spin {reply_spin!r} s: allowed 0 <= reply_spin < 1")
        self.reply_timeout = reply_timeout
        self.heartbeat_period = heartbeat_period
        self.reply_spin = reply_spin
        self._spin_gate = SpinGate(mode=busy_poll)
        self._next_hb = 0.0
        self.ports = [open_port(b) for b in self.buses]
        self._burst = False
        # received frames not yet taken into the core: (bus index, can_id, data, time)
        self._rx: collections.deque[tuple[int, int, bytes, float]] = collections.deque()

    # -- the core's state, for the loop and the reports ------------------------------
    @property
    def nodes(self) -> list[int]:
        return self.core.nodes

    @property
    def bus_nodes(self) -> list[list[int]]:
        return self.core.bus_nodes

    @property
    def master_node(self) -> int:
        return self.core.master_node

    @property
    def fb(self) -> Feedback:
        return self.core.fb

    @property
    def counters(self) -> MasterCounters:
        return self.core.counters

    @property
    def cycle(self) -> int:
        return self.core.cycle

    @property
    def rated_torque(self) -> np.ndarray:
        return self.core.rated_torque

    @property
    def max_torque(self) -> np.ndarray:
        return self.core.max_torque

    def missing_nodes(self) -> list[int]:
        return self.core.missing_nodes()

    def states(self) -> list[State]:
        return self.core.states()

    # -- low level -------------------------------------------------------------------
    def send(self, bus_index: int, can_id: int, data: bytes) -> None:
        self.ports[bus_index].send(can_id, data)

    def send_frames(self, frames: Sequence[OutFrame]) -> None:
        """Send ``frames``; those of one bus leave as one burst (one datagram on
        ``hil_fast``), or join the burst :meth:`begin_burst` opened."""
        ports = self.ports
        if self._burst or len(frames) == 1:
            for b, can_id, data in frames:
                ports[b].send(can_id, data)
            return
        for p in ports:
            p.begin_burst()
        for b, can_id, data in frames:
            ports[b].send(can_id, data)
        for p in ports:
            p.flush()

    def begin_burst(self) -> None:
        """Hold every frame sent from now on until :meth:`flush` (or the next wait), so
        that what the loop sends in between leaves as one datagram per bus."""
        for p in self.ports:
            p.begin_burst()
        self._burst = True

    def flush(self) -> None:
        """Send what was held since :meth:`begin_burst`, one burst per bus."""
        self._burst = False
        for p in self.ports:
            p.flush()

    def _receive(self, timeout: float, spin: float = 0.0) -> Rx | None:
        """Take one received frame into the core, waiting up to ``timeout`` s (busy-polling
        the first ``spin`` s of it); None if none came."""
        rx = self._rx
        if not rx:
            if self._burst:
                self.flush()
            got = wait_any(self.ports, timeout, spin)
            if not got:
                return None
            now = time.time()
            for b, frames in got:
                rx.extend((b, can_id, data, now) for can_id, data in frames)
        b, can_id, data, stamp = rx.popleft()
        return self.core.receive(b, can_id, data, stamp)

    def heartbeat(self) -> None:
        """Send the master's heartbeat if its period (wall clock) is due; the loop calls
        this once per cycle."""
        now = time.monotonic()
        if self.heartbeat_period > 0 and now >= self._next_hb:
            self._next_hb = now + self.heartbeat_period
            self.send_frames(self.core.heartbeat_frames())

    # -- NMT and SDO -----------------------------------------------------------------
    def nmt(self, command: co.NmtCommand, node: int = 0) -> None:
        self.send_frames(self.core.nmt_frames(command, node))

    def wait_bootup(self, timeout: float = 30.0, retry: float = 0.25) -> None:
        """Reset communication of every node until each has answered with its boot-up."""
        core = self.core
        core.booted.clear()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.nmt(co.NmtCommand.RESET_COMMUNICATION)
            until = min(deadline, time.monotonic() + retry)
            while time.monotonic() < until:
                self._receive(max(0.0, until - time.monotonic()))
                if core.booted >= set(core.nodes):
                    return
        missing = sorted(set(core.nodes) - core.booted)
        raise MasterError(f"no boot-up from node(s) {missing} within {timeout:.1f} s")

    def _sdo(self, node: int, request: bytes, index: int, sub: int) -> sdo.SdoFrame:
        core = self.core
        self.send_frames([core.sdo_request(node, request, index, sub)])
        deadline = time.monotonic() + self.reply_timeout
        while (left := deadline - time.monotonic()) > 0:
            if self._receive(left) is not Rx.SDO_REPLY:
                continue
            resp = core.sdo_reply
            assert resp is not None  # Rx.SDO_REPLY sets it
            if resp.kind is sdo.SdoKind.ABORT:
                raise SdoError(node, index, sub, resp.abort_code)
            return resp
        raise MasterError(f"node {node}: no SDO answer for 0x{index:04X}:{sub:02X}")

    def sdo_write(self, node: int, index: int, sub: int, dtype: DataType, value: int) -> None:
        self._sdo(node, sdo.encode_download(index, sub, pack_value(dtype, value)), index, sub)

    def sdo_read(self, node: int, index: int, sub: int, dtype: DataType) -> int:
        resp = self._sdo(node, sdo.encode_upload_request(index, sub), index, sub)
        return unpack_value(dtype, resp.data)

    def configure(
        self,
        period: float,
        heartbeat_ms: int = 0,
        following_error: tuple[float, float] | None = None,
    ) -> None:
        """Put every drive in the core's mode of operation (remapping RPDO1 to its target
        outside CST), set the cycle period, read rated torques; ``following_error``
        (window m, time s) is written to 0x6065/0x6066 in CSP (docs/design.md §1.7)."""
        core = self.core
        axis_of = core.axis_of
        mode = int(core.mode)
        for n in self.nodes:
            self.sdo_write(n, 0x1006, 0, DataType.UNSIGNED32, round(period * 1e6))
            if core.mode is not Mode.CST:
                self.remap_rpdo1(n)
            if core.mode is Mode.CSP and following_error is not None:
                window, time_s = following_error
                counts = round(window * core.counts_per_m[axis_of[n]])
                self.sdo_write(n, 0x6065, 0, DataType.UNSIGNED32, min(counts, 0xFFFFFFFE))
                self.sdo_write(n, 0x6066, 0, DataType.UNSIGNED16, min(round(time_s * 1e3), 65535))
            self.sdo_write(n, 0x6060, 0, DataType.INTEGER8, mode)
            shown = self.sdo_read(n, 0x6061, 0, DataType.INTEGER8)
            if shown != mode:
                raise MasterError(f"node {n}: modes of operation display {shown}, expected {mode}")
            if heartbeat_ms:
                word = (self.master_node << 16) | heartbeat_ms
                self.sdo_write(n, 0x1016, 1, DataType.UNSIGNED32, word)
            rated = self.sdo_read(n, 0x6076, 0, DataType.UNSIGNED32)
            self.rated_torque[axis_of[n]] = rated * 1e-3
            permille = self.sdo_read(n, 0x6072, 0, DataType.UNSIGNED16)
            self.max_torque[axis_of[n]] = permille * 1e-3 * rated * 1e-3

    def remap_rpdo1(self, node: int) -> None:
        """RPDO1 of ``node`` to the core's map by the CiA 301 procedure: invalidate the
        PDO (0x1400:1 bit 31), sub 0 := 0, the entries, sub 0 := n, validate."""
        cob = co.rpdo_id(1, node)
        u8, u32 = DataType.UNSIGNED8, DataType.UNSIGNED32
        self.sdo_write(node, 0x1400, 1, u32, cob | (1 << 31))
        self.sdo_write(node, 0x1600, 0, u8, 0)
        entries = self.core.rpdo_map.entries
        for i, e in enumerate(entries):
            self.sdo_write(node, 0x1600, i + 1, u32, e.encode())
        self.sdo_write(node, 0x1600, 0, u8, len(entries))
        self.sdo_write(node, 0x1400, 1, u32, cob)

    # -- cyclic exchange -------------------------------------------------------------
    def sync(self) -> None:
        """SYNC_k on every bus (with the 1..240 counter).

        A synchronous TPDO answers the SYNC that came before it, so whatever is queued
        before SYNC_k leaves cannot answer SYNC_k: it is taken into the core first (a
        late TPDO still updates the feedback, an EMCY is still seen) and only what
        arrives after SYNC_k counts towards :meth:`collect`. Without that, one TPDO set
        that arrived late (after its cycle's collect had given up) was taken as the next
        cycle's answer, and every cycle after it ran on the previous SYNC's feedback:
        one period of extra loop delay for the rest of the run (docs/design.md §5.1)."""
        self._take_queued()
        self.send_frames(self.core.sync_frames())

    def _take_queued(self) -> None:
        """Feed every frame already received (held or still in the ports) to the core."""
        rx = self._rx
        now = 0.0
        for b, p in enumerate(self.ports):
            frames = p.drain()
            if frames:
                now = now or time.time()
                rx.extend((b, can_id, data, now) for can_id, data in frames)
        receive = self.core.receive
        while rx:
            b, can_id, data, stamp = rx.popleft()
            receive(b, can_id, data, stamp)

    def collect(self, deadline: float | None = None) -> bool:
        """Receive TPDO_k of every drive; False if ``deadline`` (monotonic) passed first."""
        now = time.monotonic()
        end = deadline if deadline is not None else now + self.reply_timeout
        spin = self.reply_spin if self.reply_spin > 0 and self._spin_gate.open() else 0.0
        spin_until = now + spin
        core = self.core
        while not core.complete:
            # past the deadline, still take what is already queued: a process that was
            # descheduled for a while must not call frames that did arrive missing
            now = time.monotonic()
            left = end - now
            if self._receive(max(0.0, left), max(0.0, spin_until - now)) is None and left <= 0:
                return False
        return True

    def send_rpdos(self, controlwords: Sequence[int], torques: np.ndarray) -> None:
        """RPDO_k of every drive: controlword and target torque (N·m -> per mille)."""
        self.send_frames(self.core.rpdo_frames(controlwords, torques))

    def torque_permille(self, torques: np.ndarray) -> np.ndarray:
        return self.core.torque_permille(torques)

    def shutdown(self) -> None:
        for b in self.buses:
            b.shutdown()
