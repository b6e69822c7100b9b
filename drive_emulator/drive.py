"""One emulated CiA 402 servo drive in Cyclic Synchronous Torque mode.

:class:`EmulatedDrive` owns its object dictionary, its 402 and NMT states, the latched
RPDO, the communication-loss supervision and its fault reactions. It sees only
``(can_id, data)`` pairs: frames in, frames out, I/O at the edge (the emulator around
it talks to the bus and the plant). All SI <-> drive-unit conversion happens here:
positions and velocities in encoder increments (2^20 counts per motor revolution
through k_α), torques in per mille of the rated torque 0x6076.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field

from protocols import canopen as co
from protocols.cia402 import (
    TORQUE_STATES,
    Command,
    Mode,
    State,
    Status,
    decode_command,
    fault_transition,
    is_illegal,
    next_state,
    statusword,
)
from protocols.drive_od import build_drive_od, map_from_od
from protocols.od import AbortCode, Entry, SdoAbortError
from protocols.pdo import PdoLengthError, PdoMap
from protocols.sdo import SdoServer
from protocols.units import COUNTS_PER_REV, permille_from_torque, torque_from_permille

log = logging.getLogger(__name__)

_REMOTE = int(Status.REMOTE)
_INTERNAL_LIMIT = int(Status.INTERNAL_LIMIT)
_TORQUE_APPLIED = int(Status.TORQUE_APPLIED)
_TARGET_REACHED = int(Status.TARGET_REACHED)
_CST = int(Mode.CST)
_OPERATIONAL = co.NmtState.OPERATIONAL
_OP_ENABLED = State.OPERATION_ENABLED
_QUICK_STOP = State.QUICK_STOP_ACTIVE
_FAULT_REACTION = State.FAULT_REACTION_ACTIVE
_I32 = 1 << 31
_U32 = 1 << 32
# RPDO objects the drive consumes itself; any other mapped object is written to the OD
_RPDO_CW, _RPDO_TORQUE, _RPDO_OFFSET, _RPDO_OTHER = 0, 1, 2, 3
Frame = tuple[int, bytes]

# decode_command depends only on the word and the previous word's fault-reset bit
_decode_command = functools.lru_cache(maxsize=1024)(decode_command)


@dataclass
class DriveCounters:
    """What a drive noticed, reported at the end of a run."""

    syncs: int = 0
    rpdos: int = 0
    rpdo_length_errors: int = 0
    missed_rpdos: int = 0  # SYNCs with no fresh RPDO since the previous one
    first_missed_rpdo_t: float | None = None  # emulated time of the first miss (campaign latency)
    sdo_requests: int = 0
    sdo_aborts: int = 0
    illegal_commands: int = 0
    emcy_sent: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class AxisUnits:
    """The conversion between the joint (SI) and the drive's units for one axis."""

    k_alpha: float  # rad of motor per m of joint
    rated_torque: float  # N·m

    @property
    def counts_per_m(self) -> float:
        return self.k_alpha * COUNTS_PER_REV / (2.0 * math.pi)

    def position_counts(self, q: float) -> int:
        c = round(q * self.counts_per_m)
        return ((c + (1 << 31)) % (1 << 32)) - (1 << 31)  # I32 wraps like an encoder

    def torque_nm(self, permille: float) -> float:
        return torque_from_permille(permille, self.rated_torque)

    def torque_permille(self, torque: float) -> int:
        return max(-32768, min(32767, round(permille_from_torque(torque, self.rated_torque))))


class EmulatedDrive:
    """One CiA 402 node. ``on_frame`` and ``on_sync`` return the frames to send."""

    def __init__(
        self,
        node: int,
        units: AxisUnits,
        max_torque: float,
        period: float = 5e-4,
        fd: bool = True,
        has_brake: bool = True,
        brake_delay: float = 0.0,
        quick_stop_gain: float | None = None,
        standstill_velocity: float = 1e-3,
        ramp_time: float = 0.1,
    ) -> None:
        co.check_node_id(node)
        self.node = node
        self.units = units
        self.fd = fd
        self.has_brake = has_brake
        self.brake_delay = brake_delay
        self.standstill_velocity = standstill_velocity
        self.ramp_time = ramp_time
        self._ramp_since = 0.0
        # damping (N·m per m/s of joint velocity) used to ramp down on quick stop / fault
        self.quick_stop_gain = quick_stop_gain
        max_pm = min(65535, round(max_torque / units.rated_torque * 1e3))
        self.od = build_drive_od(
            node,
            rated_torque_mnm=round(units.rated_torque * 1e3),
            max_torque_permille=max_pm,
            period_us=round(period * 1e6),
            fd=fd,
        )
        self.sdo = SdoServer(self.od)
        self.counters = DriveCounters()
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.nmt = co.NmtState.BOOTUP
        self.transitions: list[tuple[float, State, State, int]] = []
        self._cw_prev = 0
        self._latched_cw: int | None = None
        self._latched_torque = 0
        self._fresh_rpdo = False
        self._applied_torque = 0.0  # N·m, what the motor produces this period
        self._brake_since: float | None = None
        self._last_counts: int | None = None
        self._velocity_counts = 0
        self._velocity_si = 0.0
        self._flags = 0
        self._pending_fault: tuple[int, int] | None = None
        self._rpdo_deadline: float | None = None
        self._last_rpdo_time = 0.0
        self.t = 0.0
        od = self.od
        self._e_cw, self._e_target = od.entry(0x6040, 0), od.entry(0x6071, 0)
        self._e_offset, self._e_max = od.entry(0x60B2, 0), od.entry(0x6072, 0)
        self._e_status, self._e_pos = od.entry(0x6041, 0), od.entry(0x6064, 0)
        self._e_vel, self._e_torque = od.entry(0x606C, 0), od.entry(0x6077, 0)
        self._e_mode, self._e_period = od.entry(0x6061, 0), od.entry(0x1006, 0)
        self._e_rpdo_timer = od.entry(0x1400, 5)
        self._counts_per_m = units.counts_per_m
        self._rated = units.rated_torque
        self._status_base = statusword(self.state, 0)
        self._held: tuple[int, State] | None = None  # (controlword, state) that changes nothing
        self._rebuild_maps()
        self.od.on_write(0x1600, self._on_mapping_write)
        self.od.on_write(0x1A00, self._on_mapping_write)
        if not fd:
            self.od.on_write(0x1A01, self._on_mapping_write)
        self.od.on_write(0x6040, self._on_controlword_sdo)
        self.od.on_write(0x6060, self._on_mode_write)
        self._enter(State.SWITCH_ON_DISABLED, 1)  # transition 0 then 1 at power-on

    # -- configuration -------------------------------------------------------------
    def _rebuild_maps(self) -> None:
        self.rpdo_map: PdoMap = map_from_od(self.od, 0x1600)
        self.tpdo_maps: list[PdoMap] = [map_from_od(self.od, 0x1A00)]
        if not self.fd:
            self.tpdo_maps.append(map_from_od(self.od, 0x1A01))
        self.rpdo_cob = self.od.get(0x1400, 1) & 0x7FF
        self.tpdo_cobs = [self.od.get(0x1800 + i, 1) & 0x7FF for i in range(len(self.tpdo_maps))]
        # per RPDO object what to do with its value, in mapping order
        self._rpdo_slots = tuple(
            {0x6040: _RPDO_CW, 0x6071: _RPDO_TORQUE, 0x60B2: _RPDO_OFFSET}.get(idx, _RPDO_OTHER)
            for idx, _sub in self.rpdo_map.objects
        )
        # per TPDO (COB-ID, its map, the OD entries it carries), resolved once per mapping;
        # the PdoMap stays the one source of the layout (its precompiled struct packs)
        self._tpdo_plan = tuple(
            (cob, pdo, tuple(self.od.entry(i, s) for i, s in pdo.objects))
            for cob, pdo in zip(self.tpdo_cobs, self.tpdo_maps, strict=True)
        )

    def _on_mapping_write(self, entry: Entry, value: int) -> None:
        if entry.subindex != 0 or value == 0:
            return  # CiA 301: entries are edited while sub 0 is 0, then sub 0 is set
        words = [self.od.get(entry.index, i + 1) for i in range(value)]
        dtypes = {(e.index, e.subindex): e.dtype for e in self.od}
        for w in words:
            idx, sub = (w >> 16) & 0xFFFF, (w >> 8) & 0xFF
            if idx >= 0x1000 and (
                (idx, sub) not in self.od or not self.od.entry(idx, sub).pdo_mappable
            ):
                raise SdoAbortError(AbortCode.CANNOT_MAP, entry.index, 0, f"0x{idx:04X}:{sub:02X}")
        try:
            pdo = PdoMap.from_words(words, dtypes)
        except (KeyError, ValueError) as exc:
            raise SdoAbortError(
                AbortCode.GENERAL_INCOMPATIBILITY, entry.index, 0, str(exc)
            ) from None
        if pdo.size > (64 if self.fd else 8):
            raise SdoAbortError(AbortCode.PDO_LENGTH_EXCEEDED, entry.index, 0, f"{pdo.size} B")
        self._rebuild_maps()

    def _on_mode_write(self, entry: Entry, value: int) -> None:
        if value not in (0, int(Mode.CST)):
            raise SdoAbortError(
                AbortCode.VALUE_RANGE, 0x6060, 0, f"mode {value}: only 10 (CST) is supported"
            )
        self.od.set(0x6061, 0, value)

    def _on_controlword_sdo(self, entry: Entry, value: int) -> None:
        self._apply_controlword(value)

    # -- state machine ---------------------------------------------------------------
    def _enter(self, new: State, transition: int) -> None:
        old = self.state
        if new is old:
            return
        self.state = new
        self._status_base = statusword(new, 0)
        self._held = None
        self.transitions.append((self.t, old, new, transition))
        log.debug("node %d: %s -> %s (transition %d)", self.node, old.name, new.name, transition)
        if new not in TORQUE_STATES:
            self._applied_torque = 0.0
        # the holding brake closes when the drive leaves Operation Enabled (and its
        # quick-stop ramp), after the brake delay; it opens on entering them
        if new in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            self._ramp_since = self.t
        ramping = new is State.FAULT_REACTION_ACTIVE and self.od.get(0x605E) == 2
        if new in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE) or ramping:
            self._brake_since = None
        elif self._brake_since is None:
            self._brake_since = self.t

    def _apply_controlword(self, cw: int) -> None:
        held = self._held
        if held is not None and held[0] == cw and held[1] is self.state and cw == self._cw_prev:
            return  # the same word again in the same state: it held the state last time
        cmd = _decode_command(cw & 0xFFFF, self._cw_prev & 0x80)
        self._cw_prev = cw
        if cmd is Command.NONE:
            return
        if self.state is State.FAULT_REACTION_ACTIVE:
            return  # the reaction runs to its end whatever the master says
        allowed_16 = self.od.get(0x605A) in (5, 6, 7, 8)
        if (
            self.state is State.QUICK_STOP_ACTIVE
            and cmd is Command.ENABLE_OPERATION
            and not allowed_16
        ):
            self.counters.illegal_commands += 1
            return
        new, tr = next_state(self.state, cmd)
        if tr is None:
            if is_illegal(self.state, cmd):
                self.counters.illegal_commands += 1
            elif cmd is not Command.FAULT_RESET:  # a hold: repeating it changes nothing
                self._held = (cw, self.state)
            return
        if tr == 15:
            self.od.set(0x603F, 0, 0)
            self.od.set(0x1001, 0, 0)
            self._pending_fault = None
        if tr == 11 and self.od.get(0x605A) == 0:
            self._enter(State.QUICK_STOP_ACTIVE, 11)
            self._enter(State.SWITCH_ON_DISABLED, 12)  # option 0: disable drive at once
            return
        self._enter(new, tr)

    def raise_fault(self, code: int, register: int = co.ErrorRegister.GENERIC) -> list[Frame]:
        """Enter Fault Reaction Active with an EMCY (transition 13)."""
        frames = self._emcy(code, register)
        self.od.set(0x603F, 0, code)
        self.od.set(0x1001, 0, self.od.get(0x1001) | register)
        new, tr = fault_transition(self.state)
        if tr is not None:
            self._enter(new, tr)
            if self.od.get(0x605E) != 2:
                self._enter(State.FAULT, 14)  # torque off: the reaction is immediate
        return frames

    def comm_loss(self, code: int) -> list[Frame]:
        """Communication lost: EMCY, then the 0x6007 abort-connection reaction."""
        option = self.od.get(0x6007)
        if option == 1:
            return self.raise_fault(code, co.ErrorRegister.COMMUNICATION)
        frames = self._emcy(code, co.ErrorRegister.COMMUNICATION)
        if option == 2 and self.state is not State.SWITCH_ON_DISABLED:
            if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                self._enter(
                    State.SWITCH_ON_DISABLED, 9 if self.state is State.OPERATION_ENABLED else 10
                )
        elif option == 3 and self.state is State.OPERATION_ENABLED:
            self._apply_quick_stop()
        return frames

    def _apply_quick_stop(self) -> None:
        if self.od.get(0x605A) == 0:
            self._enter(State.QUICK_STOP_ACTIVE, 11)
            self._enter(State.SWITCH_ON_DISABLED, 12)
        else:
            self._enter(State.QUICK_STOP_ACTIVE, 11)

    def _emcy(self, code: int, register: int) -> list[Frame]:
        self.counters.emcy_sent.append(code)
        payload = co.encode_emcy(co.Emcy(code, self.od.get(0x1001) | register))
        return [(co.emcy_id(self.node), payload)]

    # -- frames --------------------------------------------------------------------
    def on_nmt(self, command: co.NmtCommand) -> list[Frame]:
        before = self.nmt
        self.nmt = co.nmt_after(self.nmt, command)
        if command in (co.NmtCommand.RESET_NODE, co.NmtCommand.RESET_COMMUNICATION):
            return [(co.heartbeat_id(self.node), co.encode_heartbeat(co.NmtState.BOOTUP))]
        left = before is co.NmtState.OPERATIONAL and self.nmt is not co.NmtState.OPERATIONAL
        if left and self.state is State.OPERATION_ENABLED:
            return self.comm_loss(co.EmcyCode.SYNC_TIMEOUT)
        return []

    def on_sdo(self, data: bytes) -> list[Frame]:
        if self.nmt is co.NmtState.STOPPED:
            return []
        self.counters.sdo_requests += 1
        before = self.sdo.aborts
        response = self.sdo.handle(data)
        self.counters.sdo_aborts += self.sdo.aborts - before
        return [] if response is None else [(co.sdo_tx_id(self.node), response)]

    def on_rpdo(self, data: bytes) -> list[Frame]:
        """Latch an RPDO; it is applied at the next SYNC. A wrong length raises EMCY."""
        if self.nmt is not _OPERATIONAL:
            return []
        try:
            values = self.rpdo_map.decode(data)
        except PdoLengthError as exc:
            self.counters.rpdo_length_errors += 1
            code = co.EmcyCode.PDO_LENGTH_SHORT if exc.too_short else co.EmcyCode.PDO_LENGTH_LONG
            return self._emcy(code, co.ErrorRegister.COMMUNICATION)
        self.counters.rpdos += 1
        for slot, v in zip(self._rpdo_slots, values, strict=True):
            if slot == _RPDO_CW:
                self._latched_cw = v
            elif slot == _RPDO_TORQUE:
                self._latched_torque = v
            elif slot == _RPDO_OFFSET:
                self.od.set(0x60B2, 0, v)
        self._fresh_rpdo = True
        return []

    def check_rpdo_timeout(self, t: float) -> list[Frame]:
        """RPDO event timer 0x1400:5 (ms) in emulated time; 0 disables it."""
        timer_ms = self._e_rpdo_timer.value
        if timer_ms == 0 or self.nmt is not _OPERATIONAL:
            return []
        if self.state is not _OP_ENABLED:
            return []
        if t - self._last_rpdo_time > timer_ms * 1e-3 + 1e-12:
            self._last_rpdo_time = t  # one report per expiry
            return self.comm_loss(co.EmcyCode.RPDO_TIMEOUT)
        return []

    def on_sync(self, t: float, q: float, qdot: float) -> list[Frame]:
        """SYNC: apply the latched command, sample the axis, build the TPDO(s).

        ``q``/``qdot`` are the plant's true joint position and velocity at ``t``.
        """
        self.t = t
        if self.nmt is not _OPERATIONAL:
            return []
        counters = self.counters
        counters.syncs += 1
        if self._fresh_rpdo:
            self._last_rpdo_time = t
            if self._latched_cw is not None:
                self._e_cw.value = self._latched_cw  # decoded as U16: in range
                self._apply_controlword(self._latched_cw)
            self._e_target.value = self._latched_torque
        elif counters.syncs > 1:
            counters.missed_rpdos += 1
            if counters.first_missed_rpdo_t is None:
                counters.first_missed_rpdo_t = t
        self._fresh_rpdo = False
        frames = self.check_rpdo_timeout(t) if self._e_rpdo_timer.value else []
        # AxisUnits.position_counts, inline: I32 wraps like an encoder
        counts = round(q * self._counts_per_m)
        if not -_I32 <= counts < _I32:
            counts = ((counts + _I32) % _U32) - _I32
        last = self._last_counts
        if last is not None:
            # the drive's own velocity estimate: encoder difference over the period
            dt = self._e_period.value * 1e-6
            diff = ((counts - last + _I32) % _U32) - _I32
            self._velocity_counts = round(diff / dt)
        self._last_counts = counts
        self._velocity_si = qdot
        self._update_torque(qdot)
        frames += self._tpdos(counts)
        return frames

    def _update_torque(self, qdot: float) -> None:
        state = self.state
        # AxisUnits.torque_nm, inline: per mille · 1e-3 · rated torque
        limit = self._e_max.value * 1e-3 * self._rated
        if state is _OP_ENABLED and self._e_mode.value == _CST:
            demand = (self._e_target.value + self._e_offset.value) * 1e-3 * self._rated
            if demand > limit or demand < -limit:
                self._flags = _REMOTE | _INTERNAL_LIMIT | _TORQUE_APPLIED
                demand = limit if demand > 0 else -limit
            else:
                self._flags = _REMOTE | _TORQUE_APPLIED
            self._applied_torque = demand
        elif state is _QUICK_STOP or state is _FAULT_REACTION:
            self._flags = _REMOTE
            # ramp down: brake the axis with the drive's own velocity damping
            gain = self.quick_stop_gain or 0.0
            self._applied_torque = max(-limit, min(limit, -gain * qdot))
            # done at standstill, or when the ramp has run its time (a vertical axis that
            # the damping alone only lowers slowly): the brake takes over from there
            if abs(qdot) < self.standstill_velocity or self.t - self._ramp_since >= self.ramp_time:
                self._applied_torque = 0.0
                if state is _FAULT_REACTION:
                    self._enter(State.FAULT, 14)
                elif self.od.get(0x605A) in (1, 2):
                    self._enter(State.SWITCH_ON_DISABLED, 12)
                else:
                    self._flags |= _TARGET_REACHED
        else:
            self._flags = _REMOTE
            self._applied_torque = 0.0

    def _tpdos(self, counts: int) -> list[Frame]:
        vel = self._velocity_counts
        if vel > _I32 - 1:
            vel = _I32 - 1
        elif vel < -_I32:
            vel = -_I32
        self._e_status.value = (self._status_base | self._flags) & 0xFFFF
        self._e_pos.value = counts
        self._e_vel.value = vel
        # AxisUnits.torque_permille, inline
        tq = round(self._applied_torque / self._rated * 1e3)
        self._e_torque.value = -32768 if tq < -32768 else (32767 if tq > 32767 else tq)
        plan = self._tpdo_plan
        if len(plan) == 1:
            cob, pdo, entries = plan[0]
            return [(cob, pdo.encode(*[e.value for e in entries]))]
        return [(cob, pdo.encode(*[e.value for e in entries])) for cob, pdo, entries in plan]

    # -- outputs for the plant -------------------------------------------------------
    @property
    def statusword(self) -> int:
        return (self._status_base | self._flags) & 0xFFFF

    @property
    def torque(self) -> float:
        """Motor torque applied over the coming period (N·m)."""
        return self._applied_torque

    @property
    def brake_engaged(self) -> bool:
        if not self.has_brake or self._brake_since is None:
            return False
        return self.t - self._brake_since >= self.brake_delay - 1e-12

    def heartbeat(self) -> Frame:
        return (co.heartbeat_id(self.node), co.encode_heartbeat(self.nmt))
