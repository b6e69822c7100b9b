"""The cyclic loop: enable the drives, track the reference, stop (orderly or fault-stop).

Lockstep (docs/design.md §1.4): SYNC_{k+1} goes out as soon as RPDO_k is sent, so emulated time
advances by exactly T per cycle and a run is bit-for-bit reproducible for a seed; its
deadline monitor judges the controller's compute time against the period. Realtime:
SYNC on absolute CLOCK_MONOTONIC deadlines, judged on when the last RPDO went out.
Each cycle records where its wall time went: waiting for the TPDOs (bus and drive
side), computing, sending.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from controller_rt.controllers.base import Controller, ReferenceTable
from controller_rt.deadline import DeadlineMonitor
from controller_rt.master import Master, MasterError
from controller_rt.rt import AbsoluteClock
from controller_rt.supervisor import Supervisor, Trip
from hil.core.reports import TripKind
from hil.core.telemetry.loop_publish import ControllerTelemetry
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
        realtime: bool = False,
        monitor: DeadlineMonitor | None = None,
        busy_tail_ns: int = 50_000,
        max_stale: int = 3,
        overrun: tuple[int, int, int] | None = None,
        telemetry: ControllerTelemetry | None = None,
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
        self.realtime = realtime
        self.monitor = monitor
        self.busy_tail_ns = busy_tail_ns
        self.max_stale = max_stale
        self.stale_cycles = 0
        # (first cycle, cycles, extra ns): compute made late on purpose (fault injection)
        self.overrun = overrun
        self.telemetry = telemetry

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

    def make_monitor(
        self, period_ns: int, n: int, leaky_limit: int, hard_periods: float
    ) -> DeadlineMonitor:
        return DeadlineMonitor(
            period_ns,
            n,
            leaky_limit,
            hard_periods,
            lockstep=not self.realtime,
            lockstep_figure="compute",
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
        silent = 0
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
            # a drive that stopped answering must not stop the others from stopping
            self.m.sync()
            if not self.m.collect(deadline=time.monotonic() + min(0.2, self.m.reply_timeout)):
                silent += 1
                if silent >= 5:
                    log.error("stop: no TPDO from node(s) %s; NMT stop", self.m.missing_nodes())
                    break
                continue
            silent = 0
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
        """Enable, track the reference to its end (or a trip), stop.

        Lockstep: SYNC_{k+1} right after RPDO_k. Realtime: SYNC_k at the absolute
        deadline t0 + kT; TPDOs missing when the command must be computed leave that
        axis's previous feedback in use (counted; ``max_stale`` cycles in a row trip);
        late cycles are skipped, never caught up, and the reference follows the clock.
        """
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
        period_ns = round(self.period * 1e9)
        if self.monitor is None:
            self.monitor = self.make_monitor(period_ns, N, 10, 2.0)
        mon = self.monitor
        # Lockstep timing is measured and reported, but a trip on measured wall time would
        # make a lockstep run depend on the machine's load; there the deadline policy
        # judges the modelled compute time, which only an injected overrun makes late.
        policy = (
            mon
            if self.realtime
            else self.make_monitor(period_ns, N, mon.leaky_limit, mon.hard_limit_periods)
        )
        if not self.realtime:
            mon.leaky_limit, mon.hard_limit_ns = 1 << 62, 1 << 62
        t0 = time.perf_counter()
        enable_cycles = self.enable()
        log.info("all drives operation enabled after %d cycles: cyclic loop started", enable_cycles)
        # one warm-up call (first numpy paths, caches), then a clean controller state
        ctl.update(0, m.fb.q.copy(), m.fb.qdot.copy())
        ctl.reset()
        self.supervisor.reset()
        mon.reset()
        policy.reset()
        trip: Trip | None = None
        words = [CW_ENABLE_OPERATION] * n_axes
        clock = time.monotonic_ns
        limit = m.max_torque
        pace = AbsoluteClock(period_ns, self.busy_tail_ns) if self.realtime else None
        deadline = pace.start() if pace is not None else 0
        reserve_ns = min(period_ns // 3, 150_000)  # left for compute and send after collect
        stale_run = 0
        overrun = self.overrun
        tel = self.telemetry
        pose_d = ref.pose
        if tel is not None:
            diag = ctl.diagnostics()
            tel.gain_names = [f"{key}{i}" for key, v in diag.items() for i in range(np.size(v))]
            tel.event(
                enable_cycles * period_ns,
                "RUN_START",
                f"cyclic loop started after {enable_cycles} enable cycles",
            )
        k = 0
        # the first command of the run goes out now, computed from the last enable TPDO
        while k < N:
            if k > 0:
                wake = pace.wait_until(deadline) if pace is not None else 0
                a = clock()
                m.sync()
                if pace is None:
                    if not m.collect():
                        nodes = m.missing_nodes()
                        trip = Trip(
                            k,
                            k * self.period,
                            TripKind.NO_REPLY,
                            None,
                            nodes[0] if nodes else None,
                            m.reply_timeout,
                            m.reply_timeout,
                            f"no TPDO from node(s) {nodes} for SYNC of cycle {k} within "
                            f"{m.reply_timeout:.1f} s at t = {k * self.period:.4f} s",
                        )
                        lg.cycles = k
                        break
                else:
                    ok = m.collect(deadline=(deadline + period_ns - reserve_ns) / 1e9)
                    if ok:
                        stale_run = 0
                    else:
                        self.stale_cycles += 1
                        stale_run += 1
                        if stale_run > self.max_stale:
                            nodes = m.missing_nodes()
                            trip = Trip(
                                k,
                                k * self.period,
                                TripKind.NO_REPLY,
                                None,
                                nodes[0] if nodes else None,
                                float(stale_run),
                                float(self.max_stale),
                                f"no TPDO from node(s) {nodes} for {stale_run} cycles in a row "
                                f"(limit {self.max_stale}) at t = {k * self.period:.4f} s",
                            )
                            lg.cycles = k
                            break
                lg.wait_ns[k] = clock() - a
            else:
                a = wake = clock()
                if pace is not None:
                    deadline = a
            c0 = clock()
            fb = m.fb
            lg.q[k] = fb.q
            lg.qdot[k] = fb.qdot
            lg.statusword[k] = fb.statusword
            torque = ctl.update(k, fb.q, fb.qdot)
            trip = self.supervisor.check(k, ref.q[k] - fb.q, torque, m.states(), limit)
            injected = 0
            if overrun is not None and overrun[0] <= k < overrun[0] + overrun[1]:
                injected = overrun[2]
                if pace is not None:
                    spin_until = clock() + injected
                    while clock() < spin_until:  # injected overrun: compute really late
                        pass
            b = clock()
            lg.compute_ns[k] = b - c0
            if trip is not None:
                lg.cycles = k + 1
                break
            np.clip(torque, -limit, limit, out=torque)
            lg.torque[k] = torque
            m.send_rpdos(words, torque)
            end = clock()
            lg.send_ns[k] = end - b
            lg.cycles = k + 1
            if pace is not None:
                if k > 0:  # cycle 0 was not paced: its command answers the enable TPDO
                    mon.record(k, deadline, wake, b - c0, end - a, end)
            else:
                mon.record(k, a, a, b - c0, end - a, end)
                policy.record(k, a, a, injected, injected, a)
            if tel is not None:
                t_ns = (enable_cycles + k) * period_ns  # SYNC count time, as the drives stamp
                diag = ctl.diagnostics()
                gains = np.concatenate([np.ravel(v) for v in diag.values()]) if diag else None
                tel.cycle(
                    k,
                    t_ns,
                    ref.q[k],
                    fb.q,
                    fb.qdot,
                    ref.qdot[k],
                    torque,
                    gains,
                    pose_d[k] if pose_d is not None else None,
                )
                if pace is not None:
                    tel.timing(
                        k,
                        t_ns,
                        wake - deadline,
                        b - c0,
                        end - a,
                        deadline + period_ns - end,
                        end > deadline + period_ns,
                    )
                else:
                    tel.timing(
                        k, t_ns, 0, b - c0, end - a, period_ns - (b - c0), b - c0 >= period_ns
                    )
            if policy.trip is not None:
                msg = f"deadline policy: {policy.trip}"
                trip = Trip(k, k * self.period, TripKind.DEADLINE, None, None, 0.0, 0.0, msg)
                break
            k += 1
            if pace is not None:
                deadline, skipped = pace.next_deadline(clock())
                if skipped:
                    mon.note_skipped(k, skipped)
                    k += skipped  # skip, never catch up: the reference follows the clock
        if trip is not None:
            log.error("fault-stop: %s", trip.message)
            if tel is not None:
                tel.supervisor_state("TRIPPED")
                tel.event((enable_cycles + k) * period_ns, "TRIP", trip.message, trip.node or 0)
        stop_cycles = self.stop(quick=trip is not None)
        wall = time.perf_counter() - t0
        final = {n: s.name for n, s in zip(m.nodes, m.states(), strict=True)}
        return LoopResult(lg, trip, enable_cycles, stop_cycles, final, wall, list(m.counters.emcy))


# the lockstep loop is the cyclic loop with its default pacing
CyclicLoop = LockstepLoop
