"""The cyclic loop: enable the drives, track the reference, stop (orderly or fault-stop).

Lockstep (SPEC §1.4): SYNC_{k+1} goes out as soon as RPDO_k is sent, so emulated time
advances by exactly T per cycle and a run is bit-for-bit reproducible for a seed. Each
cycle records where its wall time went: waiting for the TPDOs (bus and drive side),
computing, sending.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from controller_rt.controllers.base import Controller, ReferenceTable
from controller_rt.master import Master, MasterError
from controller_rt.supervisor import Supervisor, Trip
from protocols import canopen as co
from protocols.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    State,
)

log = logging.getLogger(__name__)

ENABLE_SEQUENCE = {
    State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
    State.SWITCHED_ON: CW_ENABLE_OPERATION,
    State.OPERATION_ENABLED: CW_ENABLE_OPERATION,
    State.NOT_READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,
    State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
}


@dataclass
class RunLog:
    """Per-cycle signals of the tracking phase (SI units) and per-cycle timing (ns)."""

    t: np.ndarray
    q_d: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    torque: np.ndarray
    statusword: np.ndarray
    wait_ns: np.ndarray
    compute_ns: np.ndarray
    send_ns: np.ndarray
    cycles: int = 0


@dataclass
class LoopResult:
    log: RunLog
    trip: Trip | None
    enable_cycles: int
    stop_cycles: int
    final_states: dict[int, str]
    wall_s: float
    emcy: list[tuple[int, int, int]] = field(default_factory=list)


class LockstepLoop:
    def __init__(
        self,
        master: Master,
        controller: Controller,
        ref: ReferenceTable,
        period: float,
        supervisor: Supervisor,
        hold_torque: np.ndarray | None = None,
        max_enable_cycles: int = 200,
        max_stop_cycles: int = 400,
    ) -> None:
        self.m = master
        self.controller = controller
        self.ref = ref
        self.period = period
        self.supervisor = supervisor
        n = len(master.nodes)
        self.hold = np.zeros(n) if hold_torque is None else np.asarray(hold_torque, float)
        self.max_enable = max_enable_cycles
        self.max_stop = max_stop_cycles

    def _cycle(self, cw: list[int] | int, torque: np.ndarray) -> None:
        n = len(self.m.nodes)
        words = [cw] * n if isinstance(cw, int) else cw
        self.m.send_rpdos(words, torque)

    def _exchange(self) -> None:
        self.m.sync()
        if not self.m.collect():
            raise MasterError(
                f"cycle {self.m.cycle}: no TPDO from node(s) {self.m.missing_nodes()} within "
                f"{self.m.reply_timeout:.1f} s"
            )

    def enable(self) -> int:
        """Bring every drive to Operation Enabled through the 402 state machine."""
        for k in range(self.max_enable):
            self._exchange()
            states = self.m.states()
            if all(s is State.OPERATION_ENABLED for s in states):
                return k
            words = []
            for s in states:
                if s is State.FAULT:  # fault reset needs a rising edge of bit 7
                    words.append(CW_FAULT_RESET if k % 2 else CW_DISABLE_VOLTAGE)
                else:
                    words.append(ENABLE_SEQUENCE.get(s, CW_DISABLE_VOLTAGE))
            self._cycle(words, self.hold)
        raise MasterError(
            f"drives did not reach OPERATION_ENABLED in {self.max_enable} cycles: "
            + ", ".join(
                f"node {n} {s.name}" for n, s in zip(self.m.nodes, self.m.states(), strict=True)
            )
        )

    def stop(self, quick: bool) -> int:
        """Quick stop (fault-stop) or orderly disable; both end with every drive unpowered
        or held in Quick Stop Active at standstill, then NMT stop."""
        n = len(self.m.nodes)
        zero = np.zeros(n)
        cycles = 0
        for _ in range(self.max_stop):
            cycles += 1
            if quick:
                self._cycle(CW_QUICK_STOP, zero)
            else:
                states = self.m.states()
                cw = (
                    CW_DISABLE_VOLTAGE
                    if all(
                        s in (State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED) for s in states
                    )
                    else CW_SHUTDOWN
                )
                self._cycle(cw, self.hold)
            self._exchange()
            states = self.m.states()
            safe = all(
                s in (State.SWITCH_ON_DISABLED, State.FAULT)
                or (s is State.QUICK_STOP_ACTIVE and int(w) & (1 << 10))
                for s, w in zip(states, self.m.fb.statusword, strict=True)
            )
            if safe:
                break
        self.m.nmt(co.NmtCommand.STOP)
        return cycles

    def run(self) -> LoopResult:
        m, ref, ctl = self.m, self.ref, self.controller
        n_axes = len(m.nodes)
        N = len(ref)
        lg = RunLog(
            t=ref.t.copy(),
            q_d=ref.q.copy(),
            q=np.zeros((N, n_axes)),
            qdot=np.zeros((N, n_axes)),
            torque=np.zeros((N, n_axes)),
            statusword=np.zeros((N, n_axes), dtype=np.int64),
            wait_ns=np.zeros(N, dtype=np.int64),
            compute_ns=np.zeros(N, dtype=np.int64),
            send_ns=np.zeros(N, dtype=np.int64),
        )
        t0 = time.perf_counter()
        enable_cycles = self.enable()
        log.info("all drives operation enabled after %d cycles: cyclic loop started", enable_cycles)
        ctl.reset()
        self.supervisor.reset()
        trip: Trip | None = None
        words = [CW_ENABLE_OPERATION] * n_axes
        clock = time.perf_counter_ns
        # the first command of the run goes out now, computed from the last enable TPDO
        for k in range(N):
            if k > 0:
                a = clock()
                m.sync()
                ok = m.collect()
                lg.wait_ns[k] = clock() - a
                if not ok:
                    raise MasterError(
                        f"cycle {m.cycle}: no TPDO from node(s) {m.missing_nodes()} within "
                        f"{m.reply_timeout:.1f} s"
                    )
            a = clock()
            fb = m.fb
            lg.q[k] = fb.q
            lg.qdot[k] = fb.qdot
            lg.statusword[k] = fb.statusword
            torque = ctl.update(k, fb.q, fb.qdot)
            trip = self.supervisor.check(k, ref.q[k] - fb.q, torque, m.states())
            b = clock()
            lg.compute_ns[k] = b - a
            if trip is not None:
                lg.cycles = k + 1
                log.error("fault-stop: %s", trip.message)
                break
            lg.torque[k] = torque
            m.send_rpdos(words, torque)
            lg.send_ns[k] = clock() - b
            lg.cycles = k + 1
        stop_cycles = self.stop(quick=trip is not None)
        wall = time.perf_counter() - t0
        final = {n: s.name for n, s in zip(m.nodes, m.states(), strict=True)}
        return LoopResult(lg, trip, enable_cycles, stop_cycles, final, wall, list(m.counters.emcy))
