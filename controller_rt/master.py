"""The CANopen master: NMT, SDO client, SYNC production and the PDO exchange.

Only this module touches the buses on the controller side. It is single-threaded:
every wait is a receive with a deadline, never a sleep. Drive units are converted to
SI here, with the encoder resolution (2^20 counts/rev), the mechanism's k_α and the
rated torque read from each drive over SDO (0x6076).
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import can
import numpy as np

from hil.core.bus import to_message
from protocols import canopen as co
from protocols import sdo
from protocols.cia402 import State, state_from_statusword
from protocols.drive_od import default_maps
from protocols.od import AbortCode, DataType, pack_value, unpack_value
from protocols.pdo import PdoLengthError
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
    """The latest TPDO content of every axis, in SI units and raw words."""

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


class Master:
    """CANopen master for the drives ``bus_nodes[b]`` on ``buses[b]``."""

    def __init__(
        self,
        buses: Sequence[can.BusABC],
        bus_nodes: Sequence[Sequence[int]],
        k_alpha: Sequence[float] | np.ndarray,
        fd: bool = True,
        master_node: int = 127,
        reply_timeout: float = 2.0,
        heartbeat_period: float = 0.1,
    ) -> None:
        self.buses = list(buses)
        self.bus_nodes = [list(g) for g in bus_nodes]
        self.nodes = [n for g in bus_nodes for n in g]
        if len(k_alpha) != len(self.nodes):
            raise ValueError(f"{len(k_alpha)} k_alpha values for {len(self.nodes)} drives")
        self.fd = fd
        self.master_node = master_node
        self.reply_timeout = reply_timeout
        self.heartbeat_period = heartbeat_period
        self._next_hb = 0.0
        self.axis_of = {n: i for i, n in enumerate(self.nodes)}
        self.bus_of = {n: b for b, g in enumerate(self.bus_nodes) for n in g}
        self.counts_per_m = np.array([k * COUNTS_PER_REV / (2 * math.pi) for k in k_alpha])
        self.rated_torque = np.ones(len(self.nodes))
        self.max_torque = np.full(len(self.nodes), np.inf)  # N·m, read from 0x6072
        self.rpdo_map, self.tpdo_maps = default_maps(fd)
        self._tpdo_of: dict[int, tuple[int, int]] = {}  # cob -> (axis, tpdo index)
        for n in self.nodes:
            for i in range(len(self.tpdo_maps)):
                self._tpdo_of[co.tpdo_id(i + 1, n)] = (self.axis_of[n], i)
        self._own = {co.SYNC_ID, co.NMT_ID, co.heartbeat_id(master_node)}
        for n in self.nodes:
            self._own |= {co.rpdo_id(1, n), co.sdo_rx_id(n)}
        self.fb = Feedback.zeros(len(self.nodes))
        self._parts = np.zeros((len(self.nodes), len(self.tpdo_maps)), dtype=bool)
        self.counters = MasterCounters()
        self.cycle = 0
        self.sync_counter = 0
        self._fd_bus = [b.protocol is can.CanProtocol.CAN_FD for b in self.buses]
        try:
            self._use_select = all(b.fileno() >= 0 for b in self.buses)
        except NotImplementedError:
            self._use_select = False

    # -- low level -------------------------------------------------------------------
    def send(self, bus_index: int, can_id: int, data: bytes) -> None:
        self.buses[bus_index].send(to_message(can_id, data, self._fd_bus[bus_index]))

    def _recv_any(self, timeout: float) -> tuple[int, can.Message] | None:
        if len(self.buses) == 1:
            msg = self.buses[0].recv(timeout)
            return None if msg is None else (0, msg)
        if self._use_select:
            ready, _, _ = select.select(self.buses, [], [], timeout)
            for bus in ready:
                msg = bus.recv(0.0)
                if msg is not None:
                    return self.buses.index(bus), msg
            return None
        # interfaces without a file descriptor (virtual): poll the buses in turn with
        # short blocking receives, so a busy bus cannot starve the others
        deadline = time.monotonic() + timeout
        while True:
            for b, bus in enumerate(self.buses):
                msg = bus.recv(0.0005)
                if msg is not None:
                    return b, msg
            if time.monotonic() >= deadline:
                return None

    def _maybe_heartbeat(self) -> None:
        now = time.monotonic()
        if self.heartbeat_period > 0 and now >= self._next_hb:
            self._next_hb = now + self.heartbeat_period
            for b in range(len(self.buses)):
                self.send(
                    b,
                    co.heartbeat_id(self.master_node),
                    co.encode_heartbeat(co.NmtState.OPERATIONAL),
                )

    def _note_other(self, b: int, msg: can.Message) -> None:
        """Frames outside the cyclic exchange: EMCY is recorded, echoes ignored."""
        fn, node = co.split_cob_id(msg.arbitration_id)
        if fn is co.Function.EMCY and node in self.axis_of:
            e = co.decode_emcy(bytes(msg.data))
            self.counters.emcy.append((self.cycle, node, e.code))
            log.warning("node %d: EMCY 0x%04X at cycle %d", node, e.code, self.cycle)
        elif msg.arbitration_id in self._own or fn is co.Function.HEARTBEAT:
            return
        else:
            self.counters.unexpected_frames += 1

    # -- NMT and SDO -----------------------------------------------------------------
    def nmt(self, command: co.NmtCommand, node: int = 0) -> None:
        for b in range(len(self.buses)):
            if node == 0 or node in self.bus_nodes[b]:
                self.send(b, co.NMT_ID, co.encode_nmt(command, node))

    def wait_bootup(self, timeout: float = 30.0, retry: float = 0.25) -> None:
        """Reset communication of every node until each has answered with its boot-up."""
        seen: set[int] = set()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.nmt(co.NmtCommand.RESET_COMMUNICATION)
            until = min(deadline, time.monotonic() + retry)
            while time.monotonic() < until:
                got = self._recv_any(max(0.0, until - time.monotonic()))
                if got is None:
                    continue
                fn, node = co.split_cob_id(got[1].arbitration_id)
                if (
                    fn is co.Function.HEARTBEAT
                    and node in self.axis_of
                    and got[1].data[:1] == b"\x00"
                ):
                    seen.add(node)
                if seen >= set(self.nodes):
                    return
        missing = sorted(set(self.nodes) - seen)
        raise MasterError(f"no boot-up from node(s) {missing} within {timeout:.1f} s")

    def _sdo(self, node: int, request: bytes, index: int, sub: int) -> sdo.SdoFrame:
        b = self.bus_of[node]
        self.send(b, co.sdo_rx_id(node), request)
        deadline = time.monotonic() + self.reply_timeout
        while (left := deadline - time.monotonic()) > 0:
            got = self._recv_any(left)
            if got is None:
                continue
            if got[1].arbitration_id != co.sdo_tx_id(node):
                self._note_other(*got)
                continue
            resp = sdo.decode_response(bytes(got[1].data))
            if (resp.index, resp.subindex) != (index, sub):
                continue
            if resp.kind is sdo.SdoKind.ABORT:
                raise SdoError(node, index, sub, resp.abort_code)
            return resp
        raise MasterError(f"node {node}: no SDO answer for 0x{index:04X}:{sub:02X}")

    def sdo_write(self, node: int, index: int, sub: int, dtype: DataType, value: int) -> None:
        self._sdo(node, sdo.encode_download(index, sub, pack_value(dtype, value)), index, sub)

    def sdo_read(self, node: int, index: int, sub: int, dtype: DataType) -> int:
        resp = self._sdo(node, sdo.encode_upload_request(index, sub), index, sub)
        return unpack_value(dtype, resp.data)

    def configure(self, period: float, mode: int = 10, heartbeat_ms: int = 0) -> None:
        """Put every drive in ``mode`` (CST), set the cycle period, read rated torques."""
        for n in self.nodes:
            self.sdo_write(n, 0x1006, 0, DataType.UNSIGNED32, round(period * 1e6))
            self.sdo_write(n, 0x6060, 0, DataType.INTEGER8, mode)
            shown = self.sdo_read(n, 0x6061, 0, DataType.INTEGER8)
            if shown != mode:
                raise MasterError(f"node {n}: modes of operation display {shown}, expected {mode}")
            if heartbeat_ms:
                word = (self.master_node << 16) | heartbeat_ms
                self.sdo_write(n, 0x1016, 1, DataType.UNSIGNED32, word)
            rated = self.sdo_read(n, 0x6076, 0, DataType.UNSIGNED32)
            self.rated_torque[self.axis_of[n]] = rated * 1e-3
            permille = self.sdo_read(n, 0x6072, 0, DataType.UNSIGNED16)
            self.max_torque[self.axis_of[n]] = permille * 1e-3 * rated * 1e-3

    # -- cyclic exchange -------------------------------------------------------------
    def sync(self) -> None:
        """SYNC_k on every bus (with the 1..240 counter)."""
        self.sync_counter = co.next_sync_counter(self.sync_counter)
        payload = co.encode_sync(self.sync_counter)
        self._parts[:] = False
        self.fb.fresh[:] = False
        for b in range(len(self.buses)):
            self.send(b, co.SYNC_ID, payload)

    def collect(self, deadline: float | None = None) -> bool:
        """Receive TPDO_k of every drive; False if ``deadline`` (monotonic) passed first."""
        end = deadline if deadline is not None else time.monotonic() + self.reply_timeout
        fb = self.fb
        while not self._parts.all():
            # past the deadline, still take what is already queued: a process that was
            # descheduled for a while must not call frames that did arrive missing
            left = end - time.monotonic()
            got = self._recv_any(max(0.0, left))
            if got is None:
                if left <= 0:
                    return False
                continue
            b, msg = got
            hit = self._tpdo_of.get(msg.arbitration_id)
            if hit is None:
                self._note_other(b, msg)
                continue
            axis, part = hit
            try:
                values = self.tpdo_maps[part].decode(bytes(msg.data))
            except PdoLengthError:
                self.counters.pdo_length_errors += 1
                continue
            for (idx, _), v in zip(self.tpdo_maps[part].objects, values, strict=True):
                if idx == 0x6041:
                    fb.statusword[axis] = v
                elif idx == 0x6064:
                    fb.q[axis] = v / self.counts_per_m[axis]
                elif idx == 0x606C:
                    fb.qdot[axis] = v / self.counts_per_m[axis]
                elif idx == 0x6077:
                    fb.torque[axis] = torque_from_permille(v, self.rated_torque[axis])
            self._parts[axis, part] = True
        fb.fresh[:] = True
        self._maybe_heartbeat()
        return True

    def missing_nodes(self) -> list[int]:
        return [n for n in self.nodes if not self._parts[self.axis_of[n]].all()]

    def states(self) -> list[State]:
        return [state_from_statusword(int(w)) for w in self.fb.statusword]

    def torque_permille(self, torques: np.ndarray) -> np.ndarray:
        return np.clip(
            np.rint(permille_from_torque(torques, self.rated_torque)), -32768, 32767
        ).astype(int)

    def send_rpdos(self, controlwords: Sequence[int], torques: np.ndarray) -> None:
        """RPDO_k of every drive: controlword and target torque (N·m -> per mille)."""
        pm = self.torque_permille(torques)
        for n in self.nodes:
            a = self.axis_of[n]
            self.send(
                self.bus_of[n], co.rpdo_id(1, n), self.rpdo_map.encode(controlwords[a], int(pm[a]))
            )
        self.cycle += 1

    def shutdown(self) -> None:
        for b in self.buses:
            b.shutdown()
