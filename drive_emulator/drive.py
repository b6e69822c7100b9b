"""One emulated CiA 402 servo drive: Cyclic Synchronous Torque, Position and Velocity.

:class:`EmulatedDrive` owns its object dictionary, its 402 and NMT states, the latched
RPDO, the communication-loss supervision and its fault reactions. It sees only
``(can_id, data)`` pairs: frames in, frames out, I/O at the edge (the emulator around
it talks to the bus and the plant). All SI <-> drive-unit conversion happens here:
positions and velocities in encoder increments (2^20 counts per motor revolution
through k_α), torques in per mille of the rated torque 0x6076.

The torque of each SYNC comes from one of three laws chosen when something changes (state,
mode, halt, a stop ramp; never per SYNC): none, the CST fast path, or the motion path of
docs/design.md §1.3 and §1.7 (CSP/CSV through :mod:`drive_emulator.motion`'s cascade, the
option codes' stop ramps, torque slope), with the overspeed (0x6080, EMCY 0x8400) and CSP
following-error (0x6065/0x6066, EMCY 0x8611) faults.

NMT (CiA 301, docs/design.md §1.1): *reset node* restores the whole dictionary to its
power-on values (the defaults, or the parameters stored with 0x1010 "save"; 0x1011 "load"
forgets them) and restarts the 402 machine NOT READY TO SWITCH ON -> SWITCH ON DISABLED
with the torque off and the brake applied; *reset communication* restores 0x1000-0x1FFF.
Both answer with the boot-up frame. EMCY: every error is kept active until it clears
(a fault by the fault reset, a communication error without a fault by the next valid
RPDO), 0x1001 is the OR of the active errors' class bits, 0x1003 their history (newest
at sub 1, sub 0 the count, writing 0 clears it), an EMCY 0x0000 says the last one
cleared. EMCYs go out on 0x1014 (bit 31 set: none) no closer together than 0x1015
(100 µs units, emulated time; held ones leave at a later SYNC).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from drive_emulator.motion import Cascade, CascadeGains
from protocols import canopen as co
from protocols.cia402 import (
    DISABLE_OPERATION_OPTIONS,
    FAULT_REACTION_OPTIONS,
    HALT_OPTIONS,
    QUICK_STOP_OPTIONS,
    SHUTDOWN_OPTIONS,
    SUPPORTED_MODES,
    TORQUE_STATES,
    Command,
    Cw,
    Mode,
    Ramp,
    State,
    Status,
    decode_command,
    fault_transition,
    is_illegal,
    next_state,
    statusword,
)
from protocols.drive_od import (
    CASCADE_GAINS,
    ERROR_HISTORY_DEPTH,
    LOAD_SIGNATURE,
    SAVE_SIGNATURE,
    STORE_AREAS,
    build_drive_od,
    map_from_od,
)
from protocols.od import AbortCode, Access, Entry, SdoAbortError
from protocols.pdo import (
    MapEntry,
    PdoLengthError,
    PdoMap,
    TpdoTrigger,
    transmission_type_allowed,
)
from protocols.sdo import SdoServer
from protocols.units import COUNTS_PER_REV, permille_from_torque, torque_from_permille

log = logging.getLogger(__name__)

_REMOTE = int(Status.REMOTE)
_INTERNAL_LIMIT = int(Status.INTERNAL_LIMIT)
_TORQUE_APPLIED = int(Status.TORQUE_APPLIED)
_TARGET_REACHED = int(Status.TARGET_REACHED)
_FOLLOWING_ERROR = int(Status.FOLLOWING_ERROR)
_CST, _CSP, _CSV = int(Mode.CST), int(Mode.CSP), int(Mode.CSV)
_HALT = int(Cw.HALT)
# the torque law of the coming SYNC (docs/design.md §1.7): no torque, the CST fast path,
# or the motion path (CSP, CSV, CST with torque slope or halt, the stop ramps, a mode change)
_LAW_OFF, _LAW_CST, _LAW_MOTION = 0, 1, 2
# the actual speed may exceed the max motor speed 0x6080 by this factor before the drive
# faults with EMCY OVERSPEED (the demand itself is limited to 0x6080)
OVERSPEED_FACTOR = 1.1
# an axis that does not declare its inertia is tuned as if its max torque accelerated it
# at this many m/s² (docs/design.md §1.7)
DEFAULT_ACCELERATION = 20.0
_OPERATIONAL = co.NmtState.OPERATIONAL
_OP_ENABLED = State.OPERATION_ENABLED
_QUICK_STOP = State.QUICK_STOP_ACTIVE
_FAULT_REACTION = State.FAULT_REACTION_ACTIVE
_I32 = 1 << 31
_U32 = 1 << 32
# RPDO objects the drive consumes itself; any other mapped object is written to the OD
_RPDO_CW, _RPDO_TORQUE, _RPDO_OFFSET, _RPDO_OTHER = 0, 1, 2, 3
_RPDO_POSITION, _RPDO_VELOCITY = 4, 5
Frame = tuple[int, bytes]
# one TPDO as its trigger sends it: (COB-ID, map, the OD entries it carries, trigger)
_Triggered = tuple[int, PdoMap, tuple[Entry, ...], TpdoTrigger]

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


def motion_defaults(
    units: AxisUnits, max_torque: float, inertia: float, max_speed_rpm: float | None
) -> dict[str, int]:
    """The drive objects of docs/design.md §1.7 for one axis: cascade gains from its
    inertia (:meth:`CascadeGains.for_inertia`), quick-stop deceleration with half the max
    torque (the other half left for gravity and friction), slow-down deceleration a
    quarter of it, the max motor speed (None, an axis that declares none: 0xFFFFFFFF,
    no limit and no overspeed fault until a master writes one)."""
    g = CascadeGains.for_inertia(inertia)
    cpm = units.counts_per_m
    quick = 0.5 * max_torque / inertia  # m/s² of joint

    def u32(x: float) -> int:
        return max(1, min(0xFFFFFFFF, round(x)))

    return {
        "max_speed_rpm": 0xFFFFFFFF if max_speed_rpm is None else u32(max_speed_rpm),
        "quick_stop_deceleration": u32(quick * cpm),
        "profile_deceleration": u32(0.25 * quick * cpm),
        "kp_milli": u32(g.kp * 1e3),
        "kv_micro": u32(g.kv / units.k_alpha * 1e6),
        "ti_us": u32(g.ti * 1e6),
        "kff_permille": 1000,
    }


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
        standstill_velocity: float = 1e-3,
        ramp_time: float = 0.1,
        inertia: float | None = None,
        max_speed_rpm: float | None = None,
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
        max_pm = min(65535, round(max_torque / units.rated_torque * 1e3))
        # the cascade's default tuning and stop decelerations (docs/design.md §1.7)
        self.inertia = inertia if inertia else max_torque / DEFAULT_ACCELERATION
        self.od = build_drive_od(
            node,
            rated_torque_mnm=round(units.rated_torque * 1e3),
            max_torque_permille=max_pm,
            period_us=round(period * 1e6),
            fd=fd,
            motion=motion_defaults(units, max_torque, self.inertia, max_speed_rpm),
        )
        self.sdo = SdoServer(self.od)
        self.counters = DriveCounters()
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.nmt = co.NmtState.BOOTUP
        self.transitions: list[tuple[float, State, State, int]] = []
        self._cw_prev = 0
        self._latched_cw: int | None = None
        self._latched_torque = 0
        self._latched_position: int | None = None
        self._latched_velocity: int | None = None
        self._latched_offset: int | None = None  # 0x60B2 by RPDO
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
        self._e_demand, self._e_tpos = od.entry(0x6074, 0), od.entry(0x607A, 0)
        self._e_tvel, self._e_pofs = od.entry(0x60FF, 0), od.entry(0x60B0, 0)
        self._e_vofs, self._e_ferr = od.entry(0x60B1, 0), od.entry(0x60F4, 0)
        self._cascade = Cascade(CascadeGains(0.0, 0.0, 0.0), period)
        self._law = _LAW_OFF
        self._mode = 0  # the mode in force (0x6061)
        self._mode_pending: int | None = None  # 0x6060 written in a torque state
        self._halt = False  # controlword bit 8
        self._ramping = False  # a stop ramp runs (quick stop, fault, halt, 5/8)
        self._ramp_end = 0.0  # emulated time by which the ramp gives way to the brake
        self._pending_stop: tuple[State, int] | None = None  # transition 5/8 after its ramp
        self._fe_since: float | None = None  # following error beyond 0x6065 since
        self._counts_per_m = units.counts_per_m
        self._rated = units.rated_torque
        self._load_motion()
        self._status_base = statusword(self.state, 0)
        self._held: tuple[int, State] | None = None  # (controlword, state) that changes nothing
        self._period = period
        # called with the drive when a COB-ID it receives or sends on changes (0x1400:1,
        # 0x18xx:1, 0x1014, a reset): the group rebuilds its dispatch table
        self.on_cob_change: Callable[[EmulatedDrive], None] | None = None
        self.sync_counter = 0  # the counter of the last SYNC (set by the group if needed)
        # (q, qdot) of this drive's axis now, for SDO reads of 0x6064/0x606C (the group)
        self.sample_axis: Callable[[], tuple[float, float]] | None = None
        self._register_pdo_sdo_hooks()
        self.od.on_write(0x6040, self._on_controlword_sdo)
        self.od.on_write(0x6060, self._on_mode_write)
        for index in (0x1006, CASCADE_GAINS, 0x6065, 0x6066, 0x6080, 0x6084, 0x6085, 0x6087):
            self.od.on_write(index, self._on_motion_write)
        self.od.on_write(0x1003, self._on_error_history_write)
        self.od.on_write(0x1010, self._on_store_write)
        self.od.on_write(0x1011, self._on_restore_write)
        self.od.on_write(0x1014, self._on_emcy_cob_write)
        self.od.on_write(0x1016, self._on_consumer_write)
        self.od.on_write(0x1017, self._on_heartbeat_write)
        # called with the drive when its heartbeat producer time (0x1017) changes or the
        # node resets: the loop reschedules its heartbeat at once
        self.on_heartbeat_change: Callable[[EmulatedDrive], None] | None = None
        self._stored: dict[tuple[int, int], int] = {}  # parameters saved with 0x1010
        # active errors (code, caused a fault, extra 0x1001 bits), oldest first
        self._errors: list[tuple[int, bool, int]] = []
        self._outbox: list[Frame] = []  # frames an SDO-written controlword caused (EMCY)
        self._emcy_held: list[bytes] = []  # EMCY payloads waiting for the inhibit time
        self._last_emcy_t: float | None = None
        self._e_emcy_cob, self._e_emcy_inhibit = od.entry(0x1014, 0), od.entry(0x1015, 0)
        self._emcy_cob_word = self._e_emcy_cob.value
        self._rebuild_maps()
        self._enter(State.SWITCH_ON_DISABLED, 1)  # transition 0 then 1 at power-on

    # -- configuration -------------------------------------------------------------
    def _register_pdo_sdo_hooks(self) -> None:
        """The PDO configuration's write rules, and the read hooks that make an SDO read
        show the drive's current state (docs/design.md §1.1)."""
        od = self.od
        od.on_write(0x1400, self._on_pdo_comm_write)
        od.on_write(0x1600, self._on_mapping_write)
        for i in range(1 if self.fd else 2):
            od.on_write(0x1800 + i, self._on_pdo_comm_write)
            od.on_write(0x1A00 + i, self._on_mapping_write)
        od.on_write(0x1019, self._on_sync_counter_write)
        od.on_read(0x6041, self._read_statusword)
        for index in (0x6064, 0x606C):
            od.on_read(index, self._read_axis)
        od.on_read(0x6077, self._read_torque)

    def _rebuild_maps(self) -> None:
        """The PDOs as 0x1400/0x1600 and 0x18xx/0x1Axx now say, resolved once per
        configuration write (docs/design.md §11): the RPDO's COB-ID (None while invalid),
        and per valid TPDO its COB-ID, map, OD entries and trigger. When every valid TPDO
        goes out on every SYNC (type 1, the default) :attr:`_tpdo_plan` is the plain list
        the SYNC path encodes; otherwise it is None and :attr:`_tpdo_triggered` decides."""
        od = self.od
        self.rpdo_map: PdoMap = map_from_od(od, 0x1600)
        self.tpdo_maps: list[PdoMap] = [map_from_od(od, 0x1A00)]
        if not self.fd:
            self.tpdo_maps.append(map_from_od(od, 0x1A01))
        comm = [0x1400] + [0x1800 + i for i in range(len(self.tpdo_maps))]
        self._cob_words = {i: od.get(i, 1) for i in comm}
        word = self._cob_words[0x1400]
        self.rpdo_cob: int | None = None if word & co.COB_INVALID else word & 0x7FF
        counting = od.get(0x1019) > 0  # the SYNC carries a counter: start values apply
        plan = []
        triggered = []
        for i, pdo in enumerate(self.tpdo_maps):
            word = self._cob_words[0x1800 + i]
            if word & co.COB_INVALID:
                continue  # an invalid TPDO is not sent
            entries = tuple(od.entry(x, s) for x, s in pdo.objects)
            ttype = od.get(0x1800 + i, 2)
            start = od.get(0x1800 + i, 6) if counting else 0
            plan.append((word & 0x7FF, pdo, entries))
            trigger = TpdoTrigger(ttype, od.get(0x1800 + i, 3), od.get(0x1800 + i, 5), start)
            triggered.append((word & 0x7FF, pdo, entries, trigger))
        self.tpdo_cobs = [cob for cob, _p, _e in plan]
        every_sync = all(t.ttype == 1 and not t.waiting for *_x, t in triggered)
        self._tpdo_plan: tuple[tuple[int, PdoMap, tuple[Entry, ...]], ...] | None = (
            tuple(plan) if every_sync else None
        )
        self._tpdo_triggered = tuple(triggered)
        self._event_tpdos = tuple(x for x in triggered if x[3].event_driven)
        self.uses_sync_counter = any(t.waiting for *_x, t in triggered)
        # per RPDO object what to do with its value, in mapping order
        self._rpdo_slots = tuple(
            {
                0x6040: _RPDO_CW,
                0x6071: _RPDO_TORQUE,
                0x60B2: _RPDO_OFFSET,
                0x607A: _RPDO_POSITION,
                0x60FF: _RPDO_VELOCITY,
            }.get(idx, _RPDO_OTHER)
            for idx, _sub in self.rpdo_map.objects
        )
        more = (_RPDO_OFFSET, _RPDO_POSITION, _RPDO_VELOCITY)
        self._rpdo_more = any(slot in more for slot in self._rpdo_slots)
        if self.on_cob_change is not None:
            self.on_cob_change(self)

    def cob_ids(self) -> tuple[int | None, list[int], int | None]:
        """(RPDO COB-ID or None, the valid TPDOs' COB-IDs, EMCY COB-ID or None): what
        the dispatch table routes (docs/design.md §1.2)."""
        emcy = None if self._emcy_cob_word & co.COB_INVALID else self._emcy_cob_word & 0x7FF
        return self.rpdo_cob, list(self.tpdo_cobs), emcy

    def _reset_triggers(self) -> None:
        for *_x, trigger in self._tpdo_triggered:
            trigger.reset()

    def _pdo_valid(self, comm_index: int) -> bool:
        return not self.od.get(comm_index, 1) & co.COB_INVALID

    def _on_pdo_comm_write(self, entry: Entry, value: int) -> None:
        """0x1400 / 0x18xx written: the CiA 301 rules (aborts 0x06090030), then rebuild."""
        index, sub = entry.index, entry.subindex
        if sub == 1:
            why = co.cob_id_write_error(self._cob_words[index], value)
            if why is None and not value & co.COB_INVALID:
                if value & 0x7FF == co.SYNC_ID:
                    why = "CAN-ID 0x080 is the SYNC's"
                elif self.od.get(index + 0x200, 0) == 0:
                    why = f"nothing mapped in 0x{index + 0x200:04X}: map objects first"
            if why is not None:
                raise SdoAbortError(AbortCode.VALUE_RANGE, index, sub, why)
        elif sub == 2 and not transmission_type_allowed(value):
            raise SdoAbortError(
                AbortCode.VALUE_RANGE, index, sub, f"transmission type {value} is reserved"
            )
        elif sub in (3, 6) and self._pdo_valid(index):
            raise SdoAbortError(
                AbortCode.VALUE_RANGE, index, sub, "changes only while the PDO is invalid"
            )
        elif sub == 6 and value > 240:
            raise SdoAbortError(AbortCode.VALUE_RANGE, index, sub, f"{value} > 240")
        self._rebuild_maps()

    def _on_sync_counter_write(self, entry: Entry, value: int) -> None:
        if self.od.get(0x1006) != 0:
            raise SdoAbortError(AbortCode.DEVICE_STATE, 0x1019, 0, "changes only while 0x1006 is 0")
        if value == 1 or value > 240:
            raise SdoAbortError(AbortCode.VALUE_RANGE, 0x1019, 0, f"{value}: 0 or 2..240")
        self._rebuild_maps()

    def _on_mapping_write(self, entry: Entry, value: int) -> None:
        """0x16xx / 0x1Axx written, by the CiA 301 procedure only: with the PDO invalid
        (0x06010000 otherwise), entries while sub 0 is 0 (0x06010000), each one an object
        this direction may map (0x06040041); then sub 0 := n checks the whole map."""
        index, sub = entry.index, entry.subindex
        comm = index - 0x200
        rpdo = index < 0x1800
        if self._pdo_valid(comm):
            raise SdoAbortError(
                AbortCode.UNSUPPORTED_ACCESS, index, sub, f"0x{comm:04X}:1 is valid"
            )
        if sub != 0:
            if self.od.get(index, 0) != 0:
                raise SdoAbortError(AbortCode.UNSUPPORTED_ACCESS, index, sub, "sub 0 is not 0")
            self._check_mappable(index, sub, value, rpdo)
            return
        if value > 8:
            raise SdoAbortError(AbortCode.PDO_LENGTH_EXCEEDED, index, 0, f"{value} entries > 8")
        words = [self.od.get(index, i + 1) for i in range(value)]
        for i, w in enumerate(words):
            self._check_mappable(index, i + 1, w, rpdo)
        dtypes = {(e.index, e.subindex): e.dtype for e in self.od}
        try:
            pdo = PdoMap.from_words(words, dtypes)
        except (KeyError, ValueError) as exc:
            raise SdoAbortError(AbortCode.GENERAL_INCOMPATIBILITY, index, 0, str(exc)) from None
        if pdo.size > (64 if self.fd else 8):
            raise SdoAbortError(AbortCode.PDO_LENGTH_EXCEEDED, index, 0, f"{pdo.size} B")
        self._rebuild_maps()

    def _check_mappable(self, index: int, sub: int, word: int, rpdo: bool) -> None:
        m = MapEntry.decode(word)
        if word == 0 or m.is_dummy:
            return  # an entry cleared, or a dummy (a gap in the frame)
        e = self.od.entry(m.index, m.subindex) if (m.index, m.subindex) in self.od else None
        ok = e is not None and e.pdo_mappable
        if e is not None and ok:
            ok = e.access in ((Access.RW, Access.WO) if rpdo else (Access.RW, Access.RO))
        if not ok:
            raise SdoAbortError(
                AbortCode.CANNOT_MAP, index, sub, f"0x{m.index:04X}:{m.subindex:02X}"
            )

    def _read_statusword(self, entry: Entry) -> None:
        """0x6041 now: the state as it is (a fault signalled a moment ago included); the
        SYNC-computed flags only while the drive is in a torque state."""
        flags = self._flags if self.state in TORQUE_STATES else self._flags & _REMOTE
        entry.value = (self._status_base | flags) & 0xFFFF

    def _read_axis(self, entry: Entry) -> None:
        """0x6064 / 0x606C now: the axis as the plant has it at this moment (the group's
        :attr:`sample_axis`), not as it was at the last SYNC."""
        if self.sample_axis is None:
            return
        q, qdot = self.sample_axis()
        self._e_pos.value = self.units.position_counts(q)
        vel = round(qdot * self._counts_per_m)
        self._e_vel.value = max(-_I32, min(_I32 - 1, vel))

    def _read_torque(self, entry: Entry) -> None:
        entry.value = self.units.torque_permille(self._applied_torque)

    def _on_mode_write(self, entry: Entry, value: int) -> None:
        """0x6060: a supported mode (0x6502) takes effect at once where the drive produces
        no torque, else at the next SYNC, bumplessly (0x6061 shows it from then on)."""
        if value != 0 and value not in SUPPORTED_MODES:
            allowed = ", ".join(f"{int(m)} ({m.name})" for m in sorted(SUPPORTED_MODES))
            raise SdoAbortError(
                AbortCode.VALUE_RANGE, 0x6060, 0, f"mode {value}: supported are {allowed}"
            )
        if self.state in TORQUE_STATES and self.nmt is _OPERATIONAL:
            self._mode_pending = value
            self._law = _LAW_MOTION  # the motion path switches at the next SYNC
        else:
            self._set_mode(value)

    def _set_mode(self, value: int) -> None:
        self._mode_pending = None
        self._mode = value
        self.od.set(0x6061, 0, value)
        self._cascade.reset(self._applied_torque)
        self._relaw()

    def _on_motion_write(self, entry: Entry, value: int) -> None:
        self._load_motion()

    def _load_motion(self) -> None:
        """The cascade gains, limits and decelerations in SI from their objects."""
        od, ka, cpm = self.od, self.units.k_alpha, self._counts_per_m
        period = self._e_period.value * 1e-6
        if period > 0:  # 0x1006 = 0 (no SYNC producer period) keeps the last one
            self._cascade.period = period
        self._cascade.set_gains(
            CascadeGains(
                kp=od.get(CASCADE_GAINS, 1) * 1e-3,
                kv=od.get(CASCADE_GAINS, 2) * 1e-6 * ka,
                ti=od.get(CASCADE_GAINS, 3) * 1e-6,
                kff=od.get(CASCADE_GAINS, 4) * 1e-3,
            )
        )
        self._vmax = od.get(0x6080) / 60.0 * 2.0 * math.pi / ka  # m/s of joint
        self._overspeed = OVERSPEED_FACTOR * self._vmax
        self._decel = {
            Ramp.SLOW_DOWN: od.get(0x6084) / cpm,
            Ramp.QUICK_STOP: od.get(0x6085) / cpm,
            Ramp.CURRENT_LIMIT: math.inf,
            Ramp.VOLTAGE_LIMIT: math.inf,
        }
        self._slope = od.get(0x6087) * 1e-3 * self._rated * self._cascade.period
        window = od.get(0x6065)
        self._fe_window = math.inf if window == 0xFFFFFFFF else window / cpm
        self._fe_time = od.get(0x6066) * 1e-3
        self._relaw()

    def _relaw(self) -> None:
        """The torque law of the coming SYNCs, from the state, the mode and the stops."""
        st = self.state
        if self._mode_pending is not None or self._ramping:
            self._law = _LAW_MOTION
        elif st is not _OP_ENABLED:
            self._law = _LAW_MOTION if st in TORQUE_STATES else _LAW_OFF
        elif self._mode == _CST and not self._halt and not self._slope:
            self._law = _LAW_CST
        elif self._mode in (_CST, _CSP, _CSV):
            self._law = _LAW_MOTION
        else:
            self._law = _LAW_OFF

    def _on_controlword_sdo(self, entry: Entry, value: int) -> None:
        self._apply_controlword(value)

    def _on_error_history_write(self, entry: Entry, value: int) -> None:
        if entry.subindex != 0 or value != 0:
            raise SdoAbortError(
                AbortCode.VALUE_RANGE, 0x1003, entry.subindex, f"{value}: only 0 (clear) allowed"
            )
        for i in range(1, ERROR_HISTORY_DEPTH + 1):
            self.od.set(0x1003, i, 0)

    def _on_store_write(self, entry: Entry, value: int) -> None:
        if value != SAVE_SIGNATURE:
            raise SdoAbortError(
                AbortCode.DATA_STORE, 0x1010, entry.subindex, f"0x{value:08X} is not 'save'"
            )
        entry.value = 1
        low, high = STORE_AREAS[entry.subindex]
        for key, value in self.od.parameters().items():
            if low <= key[0] <= high and key[0] not in (0x1010, 0x1011):
                self._stored[key] = value
        log.info("node %d: %d parameters stored", self.node, len(self._stored))

    def _on_restore_write(self, entry: Entry, value: int) -> None:
        if value != LOAD_SIGNATURE:
            raise SdoAbortError(
                AbortCode.DATA_STORE, 0x1011, entry.subindex, f"0x{value:08X} is not 'load'"
            )
        entry.value = 1
        low, high = STORE_AREAS[entry.subindex]  # the defaults come back at the next reset
        self._stored = {k: v for k, v in self._stored.items() if not low <= k[0] <= high}

    def _on_emcy_cob_write(self, entry: Entry, value: int) -> None:
        why = co.cob_id_write_error(self._emcy_cob_word, value)
        if why is not None:
            raise SdoAbortError(AbortCode.VALUE_RANGE, 0x1014, 0, why)
        self._emcy_cob_word = value
        if self.on_cob_change is not None:
            self.on_cob_change(self)

    def _on_consumer_write(self, entry: Entry, value: int) -> None:
        node, ms = (value >> 16) & 0xFF, value & 0xFFFF
        if value >> 24 or node > co.MAX_NODE_ID:
            raise SdoAbortError(
                AbortCode.VALUE_RANGE, 0x1016, entry.subindex, f"0x{value:08X}: node id 0..127"
            )
        if node and ms:
            for e in self.od.subentries(0x1016)[1:]:
                w = e.value
                if e.subindex != entry.subindex and (w >> 16) & 0xFF == node and w & 0xFFFF:
                    raise SdoAbortError(
                        AbortCode.GENERAL_INCOMPATIBILITY,
                        0x1016,
                        entry.subindex,
                        f"node {node} is already consumed by sub {e.subindex}",
                    )

    def _on_heartbeat_write(self, entry: Entry, value: int) -> None:
        if self.on_heartbeat_change is not None:
            self.on_heartbeat_change(self)

    # -- NMT resets ----------------------------------------------------------------
    def _reset(self, node: bool) -> None:
        """NMT reset node (``node``) or reset communication (docs/design.md §1.1)."""
        keep = frozenset({0x1001, 0x1003})  # error state: reset node clears it below
        if node:
            self.od.restore(stored=self._stored, keep=keep)
            self._errors = []
            self._pending_fault = None
            for i in range(ERROR_HISTORY_DEPTH + 1):
                self.od.set(0x1003, i, 0)
            self.od.set(0x1001, 0, 0)
            self._restart_402()
        else:
            self.od.restore(0x1000, 0x1FFF, self._stored, keep)
        self._emcy_cob_word = self._e_emcy_cob.value
        self._emcy_held = []
        self._last_emcy_t = None
        self._rebuild_maps()
        if node:
            self._mode = self.od.get(0x6061)
        self._load_motion()  # restore() runs no write hook: 0x1006 and the 0x6xxx objects
        if self.on_heartbeat_change is not None:
            self.on_heartbeat_change(self)

    def _restart_402(self) -> None:
        """The application restarts: NOT READY TO SWITCH ON, then SWITCH ON DISABLED
        (transitions 0 and 1), torque off, brake applied at once, nothing latched."""
        self._latched_cw = None
        self._latched_torque = 0
        self._latched_position = self._latched_velocity = self._latched_offset = None
        self._mode_pending = self._pending_stop = self._fe_since = None
        self._halt = self._ramping = False
        self._fresh_rpdo = False
        self._cw_prev = 0
        self._held = None
        self._flags = 0
        self._applied_torque = 0.0
        self._last_counts = None
        self._velocity_counts = 0
        self._last_rpdo_time = self.t
        self._brake_since = self.t - self.brake_delay  # engaged now
        old, self.state = self.state, State.NOT_READY_TO_SWITCH_ON
        self.transitions.append((self.t, old, self.state, 0))
        self._status_base = statusword(self.state, 0)
        self._enter(State.SWITCH_ON_DISABLED, 1)
        self._e_status.value = self.statusword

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
        self._pending_stop = None
        self._ramping = False
        ramp = Ramp.NONE
        if new is State.QUICK_STOP_ACTIVE:
            ramp = QUICK_STOP_OPTIONS.get(self.od.get(0x605A), (Ramp.QUICK_STOP, False))[0]
        elif new is State.FAULT_REACTION_ACTIVE:
            ramp = FAULT_REACTION_OPTIONS.get(self.od.get(0x605E), Ramp.NONE)
        elif new is State.OPERATION_ENABLED:
            self._cascade.reset(self._applied_torque)  # bumpless from what was applied
            if self._halt:
                self._start_ramp(HALT_OPTIONS.get(self.od.get(0x605D), Ramp.SLOW_DOWN))
        if ramp is not Ramp.NONE:
            self._start_ramp(ramp)
        # the holding brake closes when the drive leaves Operation Enabled (and its stop
        # ramps), after the brake delay; it opens on entering them
        if new is State.OPERATION_ENABLED or ramp is not Ramp.NONE:
            self._brake_since = None
        elif self._brake_since is None:
            self._brake_since = self.t
        self._relaw()

    def _start_ramp(self, ramp: Ramp) -> None:
        """A stop ramp from the present velocity (docs/design.md §1.3, §1.7); past its
        nominal duration plus ``ramp_time`` it gives way to the brake."""
        decel = self._decel[ramp]
        v = self._velocity_si
        self._cascade.reset(self._applied_torque)
        self._cascade.start_ramp(v, decel)
        self._ramping = True
        self._ramp_since = self.t
        self._ramp_end = self.t + abs(v) / decel + self.ramp_time
        self._relaw()

    def _apply_controlword(self, cw: int) -> None:
        held = self._held
        if held is not None and held[0] == cw and held[1] is self.state and cw == self._cw_prev:
            return  # the same word again in the same state: it held the state last time
        halt = bool(cw & _HALT)
        if halt is not self._halt:
            self._on_halt(halt)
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
            self._pending_fault = None
            self._outbox += self._clear_errors(faults=True)
        if tr == 11:
            self._apply_quick_stop()
            return
        if tr in (5, 8):
            if self._pending_stop is not None:
                return  # its ramp runs: the transition follows at standstill
            options = SHUTDOWN_OPTIONS if tr == 8 else DISABLE_OPERATION_OPTIONS
            if options.get(self.od.get(0x605B if tr == 8 else 0x605C)) is Ramp.SLOW_DOWN:
                self._start_ramp(Ramp.SLOW_DOWN)
                self._pending_stop = (new, tr)
                return
        self._enter(new, tr)

    def _on_halt(self, halt: bool) -> None:
        """Controlword bit 8 (0x605D): the axis stops and is held in Operation Enabled;
        clearing it resumes the mode from where the axis is."""
        self._halt = halt
        if self.state is not _OP_ENABLED or self._pending_stop is not None:
            return
        if halt:
            self._start_ramp(HALT_OPTIONS.get(self.od.get(0x605D), Ramp.SLOW_DOWN))
        else:
            self._ramping = False
            self._cascade.reset(self._applied_torque)
            self._relaw()

    def raise_fault(self, code: int, register: int = co.ErrorRegister.GENERIC) -> list[Frame]:
        """Enter Fault Reaction Active with an EMCY (transition 13); 0x605E = 0 ends the
        reaction at once (torque off), else its ramp ends it (transition 14)."""
        frames = self._emcy(code, register, fault=True)
        self.od.set(0x603F, 0, code)
        new, tr = fault_transition(self.state)
        if tr is not None:
            self._enter(new, tr)
            if not self._ramping:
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
        """Transition 11; 0x605A = 0 disables the drive at once (11 then 12)."""
        self._enter(State.QUICK_STOP_ACTIVE, 11)
        if not self._ramping:
            self._enter(State.SWITCH_ON_DISABLED, 12)

    # -- errors and EMCY ------------------------------------------------------------
    def _error_register(self) -> int:
        """0x1001: bit 0 with any active error, and each one's class bits."""
        reg = 0
        for code, _fault, register in self._errors:
            reg |= co.error_register_bits(code) | register
        return reg | co.ErrorRegister.GENERIC if reg else 0

    def _emcy(self, code: int, register: int, fault: bool = False) -> list[Frame]:
        """An error occurred: make it active, record it in 0x1003, send its EMCY."""
        if not any(c == code and f == fault for c, f, _r in self._errors):
            self._errors.append((code, fault, register))
        reg = self._error_register()
        self.od.set(0x1001, 0, reg)
        history = [self.od.get(0x1003, i) for i in range(1, ERROR_HISTORY_DEPTH)]
        for i, word in enumerate([code, *history], start=1):
            self.od.set(0x1003, i, word)
        self.od.set(0x1003, 0, min(ERROR_HISTORY_DEPTH, self.od.get(0x1003) + 1))
        return self._send_emcy(code, reg)

    def _clear_errors(self, faults: bool) -> list[Frame]:
        """The errors that caused a fault (``faults``: fault reset) or the communication
        errors without one (a valid RPDO) clear; EMCY 0x0000 once none is left."""
        left = [e for e in self._errors if e[1] is not faults]
        if len(left) == len(self._errors):
            return []
        self._errors = left
        self.od.set(0x1001, 0, self._error_register())
        if left:
            return []
        return self._send_emcy(co.EmcyCode.NO_ERROR, 0)

    def _send_emcy(self, code: int, register: int) -> list[Frame]:
        word = self._emcy_cob_word
        if word & (1 << 31):
            return []  # EMCY not valid (0x1014 bit 31)
        self.counters.emcy_sent.append(code)
        payload = co.encode_emcy(co.Emcy(code, register))
        inhibit = self._e_emcy_inhibit.value * 1e-4
        last = self._last_emcy_t
        if inhibit and (self._emcy_held or (last is not None and self.t - last < inhibit - 1e-12)):
            self._emcy_held.append(payload)
            return []
        self._last_emcy_t = self.t
        return [(word & 0x7FF, payload)]

    def _release_emcy(self) -> list[Frame]:
        """The held EMCY whose inhibit time has run out (one per inhibit time)."""
        last = self._last_emcy_t
        if last is not None and self.t - last < self._e_emcy_inhibit.value * 1e-4 - 1e-12:
            return []
        self._last_emcy_t = self.t
        return [(self._emcy_cob_word & 0x7FF, self._emcy_held.pop(0))]

    # -- frames --------------------------------------------------------------------
    def on_nmt(self, command: co.NmtCommand) -> list[Frame]:
        """NMT module control: a stopped node still obeys it (CiA 301); the resets end in
        PRE-OPERATIONAL after the boot-up frame."""
        before = self.nmt
        self.nmt = co.nmt_after(self.nmt, command)
        out: list[Frame] = []
        left = before is co.NmtState.OPERATIONAL and self.nmt is not co.NmtState.OPERATIONAL
        if command is co.NmtCommand.RESET_NODE:
            self._reset(node=True)  # the application restarts: no reaction to run first
        else:
            if left and self.state is State.OPERATION_ENABLED:
                out = self.comm_loss(co.EmcyCode.SYNC_TIMEOUT)
            if command is co.NmtCommand.RESET_COMMUNICATION:
                self._reset(node=False)
        if command in (co.NmtCommand.RESET_NODE, co.NmtCommand.RESET_COMMUNICATION):
            out.append((co.heartbeat_id(self.node), co.encode_heartbeat(co.NmtState.BOOTUP)))
        if self.nmt is _OPERATIONAL and before is not _OPERATIONAL:
            self._reset_triggers()  # TPDO schedules start afresh in OPERATIONAL (CiA 301)
        return out

    def on_sdo(self, data: bytes) -> list[Frame]:
        if self.nmt is co.NmtState.STOPPED:
            return []
        self.counters.sdo_requests += 1
        before = self.sdo.aborts
        tx = co.sdo_tx_id(self.node)
        out = [(tx, r) for r in self.sdo.respond(data)]
        self.counters.sdo_aborts += self.sdo.aborts - before
        if self._outbox:  # e.g. the EMCY 0x0000 of a fault reset written by SDO
            out += self._outbox
            self._outbox = []
        if self._event_tpdos and self.nmt is _OPERATIONAL:
            out += self._changed_event_tpdos()
        return out

    def _changed_event_tpdos(self) -> list[Frame]:
        """The event-driven TPDOs (254/255) whose content an SDO write just changed (a
        controlword written by SDO changes the statusword), inhibit time permitting."""
        self._read_statusword(self._e_status)
        return self._fire(self._event_tpdos, event=True)

    def _fire(self, tpdos: tuple[_Triggered, ...], event: bool) -> list[Frame]:
        """The frames of the TPDOs whose trigger says "now" at a SYNC (or an event)."""
        t, counter = self.t, self.sync_counter
        out = []
        for cob, pdo, entries, trigger in tpdos:
            payload = pdo.encode(*[e.value for e in entries])
            if trigger.on_event(t, payload) if event else trigger.on_sync(counter, t, payload):
                out.append((cob, payload))
        return out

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
                self._latched_offset = v
            elif slot == _RPDO_POSITION:
                self._latched_position = v
            elif slot == _RPDO_VELOCITY:
                self._latched_velocity = v
        self._fresh_rpdo = True
        if self._errors:  # communication is back: its errors without a fault clear
            return self._clear_errors(faults=False)
        return []

    def check_rpdo_timeout(self, t: float) -> list[Frame]:
        """RPDO event timer 0x1400:5 (ms) in emulated time; 0 disables it."""
        timer_ms = self._e_rpdo_timer.value
        if timer_ms == 0 or self.nmt is not _OPERATIONAL or self.rpdo_cob is None:
            return []  # (an invalid RPDO is not expected)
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
        self._velocity_si = qdot  # a stop ramp commanded now starts from it
        counters = self.counters
        counters.syncs += 1
        if self._fresh_rpdo:
            self._last_rpdo_time = t
            if self._latched_cw is not None:
                self._e_cw.value = self._latched_cw  # decoded as U16: in range
                self._apply_controlword(self._latched_cw)
            self._e_target.value = self._latched_torque
            if self._rpdo_more:  # targets beyond the default mapping, applied at SYNC too
                self._apply_latched_targets()
        elif counters.syncs > 1:
            counters.missed_rpdos += 1
            if counters.first_missed_rpdo_t is None:
                counters.first_missed_rpdo_t = t
        self._fresh_rpdo = False
        frames = self.check_rpdo_timeout(t) if self._e_rpdo_timer.value else []
        if self._outbox:  # the EMCY 0x0000 of a fault reset by RPDO, a held EMCY
            frames += self._outbox
            self._outbox = []
        if self._emcy_held:
            frames += self._release_emcy()
        self._velocity_si = qdot
        # AxisUnits.position_counts, inline: I32 wraps like an encoder
        counts = round(q * self._counts_per_m)
        if not -_I32 <= counts < _I32:
            counts = ((counts + _I32) % _U32) - _I32
        last = self._last_counts
        if last is not None:
            # the drive's own velocity estimate: encoder difference over the period
            dt = self._e_period.value * 1e-6 or self._period  # 0x1006 = 0: no SYNC period
            diff = ((counts - last + _I32) % _U32) - _I32
            self._velocity_counts = round(diff / dt)
        self._last_counts = counts
        law = self._law
        if law == _LAW_CST:  # the CST fast path, as before the cascade existed
            # AxisUnits.torque_nm, inline: per mille · 1e-3 · rated torque
            limit = self._e_max.value * 1e-3 * self._rated
            pm = self._e_target.value + self._e_offset.value
            self._e_demand.value = pm if -32768 <= pm <= 32767 else (32767 if pm > 0 else -32768)
            demand = pm * 1e-3 * self._rated
            if demand > limit or demand < -limit:
                self._flags = _REMOTE | _INTERNAL_LIMIT | _TORQUE_APPLIED
                demand = limit if demand > 0 else -limit
            else:
                self._flags = _REMOTE | _TORQUE_APPLIED
            self._applied_torque = demand
            if qdot > self._overspeed or qdot < -self._overspeed:
                self._overspeed_fault(qdot)
        elif law == _LAW_OFF:
            self._flags = _REMOTE
            self._applied_torque = 0.0
        else:
            self._update_motion(q, qdot)
        if self._outbox:  # an EMCY of a fault the torque path detected
            frames += self._outbox
            self._outbox = []
        frames += self._tpdos(counts)
        return frames

    def _apply_latched_targets(self) -> None:
        if self._latched_position is not None:
            self._e_tpos.value = self._latched_position
        if self._latched_velocity is not None:
            self._e_tvel.value = self._latched_velocity
        if self._latched_offset is not None:
            self._e_offset.value = self._latched_offset

    def _overspeed_fault(self, qdot: float) -> None:
        rpm = abs(qdot) * self.units.k_alpha * 60.0 / (2.0 * math.pi)
        log.warning(
            "node %d: overspeed %.0f rpm (0x6080 = %d rpm)", self.node, rpm, self.od.get(0x6080)
        )
        self._outbox += self.raise_fault(co.EmcyCode.OVERSPEED, co.ErrorRegister.GENERIC)
        if self.state not in TORQUE_STATES:
            self._flags = _REMOTE

    def _update_motion(self, q: float, qdot: float) -> None:
        """The motion path (docs/design.md §1.7): a pending mode change, the stop ramps,
        CSP and CSV through the cascade, CST with torque slope; limits and faults."""
        if self._mode_pending is not None:
            self._set_mode(self._mode_pending)
        state = self.state
        rated = self._rated
        limit = self._e_max.value * 1e-3 * rated
        c = self._cascade
        flags = _REMOTE
        if self._ramping:
            torque, stopped = c.ramp(q, qdot, limit, self.standstill_velocity)
            if stopped or self.t >= self._ramp_end - 1e-12:
                self._ramp_done(state)
                if self.state not in TORQUE_STATES:
                    self._flags = flags
                    self._applied_torque = 0.0
                    self._e_demand.value = 0
                    return
                if self.state is not _OP_ENABLED or self._halt:
                    flags |= _TARGET_REACHED  # held at standstill
        elif state is not _OP_ENABLED:  # a torque state with no ramp (held)
            torque = c.ramp(q, qdot, limit, self.standstill_velocity)[0]
            flags |= _TARGET_REACHED
        else:
            mode = self._mode
            offset = self._e_offset.value * 1e-3 * rated
            cpm = self._counts_per_m
            if mode == _CSP:
                target = (self._e_tpos.value + self._e_pofs.value) / cpm
                v_ref = c.velocity_demand(target, q, self._vmax, self._e_vofs.value / cpm)
                torque = c.velocity(v_ref, qdot, limit, offset)
                err = target - q
                fe = round(err * cpm)
                self._e_ferr.value = fe if -_I32 <= fe < _I32 else (_I32 - 1 if fe > 0 else -_I32)
                flags |= _TORQUE_APPLIED
                if err > self._fe_window or err < -self._fe_window:
                    flags |= _FOLLOWING_ERROR
                    if self._fe_since is None:
                        self._fe_since = self.t
                    if self.t - self._fe_since >= self._fe_time - 1e-12:
                        self._fe_since = None
                        log.warning("node %d: following error %d increments", self.node, fe)
                        self._outbox += self.raise_fault(
                            co.EmcyCode.FOLLOWING_ERROR, co.ErrorRegister.GENERIC
                        )
                else:
                    self._fe_since = None
            elif mode == _CSV:
                v_ref = (self._e_tvel.value + self._e_vofs.value) / cpm
                vmax = self._vmax
                v_ref = vmax if v_ref > vmax else (-vmax if v_ref < -vmax else v_ref)
                torque = c.velocity(v_ref, qdot, limit, offset)
                flags |= _TORQUE_APPLIED
            else:  # CST with a torque slope 0x6087
                # the fast path's arithmetic: without a slope the same torque to the bit
                demand = (self._e_target.value + self._e_offset.value) * 1e-3 * rated
                slope = self._slope
                last = self._applied_torque
                if slope and demand > last + slope:
                    demand = last + slope
                elif slope and demand < last - slope:
                    demand = last - slope
                torque = limit if demand > limit else (-limit if demand < -limit else demand)
                flags |= _TORQUE_APPLIED
        if torque >= limit or torque <= -limit:
            flags |= _INTERNAL_LIMIT
        if self.state in TORQUE_STATES:
            self._applied_torque = torque
            tq = round(torque / rated * 1e3)
            self._e_demand.value = -32768 if tq < -32768 else (32767 if tq > 32767 else tq)
            self._flags = flags
        else:  # faulted in this period: torque off, no target followed
            self._flags = _REMOTE
        if (qdot > self._overspeed or qdot < -self._overspeed) and self.state is _OP_ENABLED:
            self._overspeed_fault(qdot)

    def _ramp_done(self, state: State) -> None:
        """The stop ramp has reached standstill (or its time): what its cause says next."""
        if state is _FAULT_REACTION:
            self._enter(State.FAULT, 14)
        elif state is _QUICK_STOP:
            if not QUICK_STOP_OPTIONS.get(self.od.get(0x605A), (Ramp.NONE, False))[1]:
                self._enter(State.SWITCH_ON_DISABLED, 12)
        elif self._pending_stop is not None:
            new, tr = self._pending_stop
            self._enter(new, tr)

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
        if plan is None:  # a TPDO that does not go out on every SYNC: its trigger decides
            return self._fire(self._tpdo_triggered, event=False)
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
