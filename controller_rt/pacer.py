"""What paces the cyclic loop's tracking cycles: when SYNC_k goes out, how long the TPDOs
are waited for, how a cycle is judged (docs/design.md §1.4, §5).

This module owns the difference between the two modes, chosen once when the loop is
built; the loop's cycle (``controller_rt.loop.CyclicLoop``) is the same for both:

- :class:`LockstepPacer`: SYNC_{k+1} right after RPDO_k, so emulated time advances by
  exactly one period per cycle and a run is reproducible for a seed. RPDO_k and
  SYNC_{k+1} leave as one burst (one datagram per bus on ``hil_fast``). Missing TPDOs after
  ``reply_timeout`` trip; an injected controller overrun is *modelled* (handed to the
  deadline monitor, never spent), and the monitor judges that modelled compute time only.
- :class:`RealtimePacer`: SYNC_k at the absolute ``CLOCK_MONOTONIC`` deadline t0 + kT
  (:class:`hil.core.rt.AbsoluteClock`); TPDOs missing when the command must be
  computed leave that axis's previous feedback in use (counted; more than ``max_stale``
  cycles in a row trip); late cycles are skipped, never caught up; an injected overrun is
  spent as a busy wait, and the monitor judges the measured times.

Both hand back the per-cycle figures in the same shape (:class:`CycleTimes`,
:class:`TimingFigures`), so the loop records and publishes them without asking which
mode it runs in.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

from controller_rt.deadline import DeadlineMonitor, Judge
from controller_rt.master import Master
from controller_rt.supervisor import Trip
from hil.core.reports import TripKind
from hil.core.rt import AbsoluteClock

clock = time.monotonic_ns


@dataclass
class CycleTimes:
    """When cycle k's SYNC was due, when the loop woke for it, when SYNC_k was sent and
    how long the TPDOs took to arrive (all ns, ``CLOCK_MONOTONIC``)."""

    deadline: int
    wake: int
    start: int
    wait_ns: int = 0


@dataclass
class TimingFigures:
    """A cycle's timing as the telemetry's TimingSample carries it (ns)."""

    wake_latency_ns: int
    compute_ns: int
    end_to_end_ns: int
    slack_ns: int
    missed: bool


class Pacer(Protocol):
    """The mode-dependent part of a tracking cycle (see the module docstring)."""

    judge: Judge

    def first_cycle(self, last_sync_ns: int) -> CycleTimes:
        """Start the tracking phase; cycle 0 answers the last enable TPDO, so it sends no
        SYNC of its own. ``last_sync_ns`` is when the enable phase's last SYNC went out:
        the SYNC cadence the drives supervise continues from it."""
        ...

    def open_cycle(self, k: int, m: Master) -> CycleTimes | Trip:
        """Wait for cycle k's slot, send SYNC_k, collect TPDO_k through ``m`` (k ≥ 1); a
        Trip if the drives did not answer as the mode requires."""
        ...

    def spend(self, extra_ns: int) -> None:
        """Carry out an injected compute overrun of ``extra_ns``."""
        ...

    def record(
        self, mon: DeadlineMonitor, k: int, t: CycleTimes, compute_ns: int, end: int, injected: int
    ) -> None:
        """Record cycle k in the run's deadline monitor."""
        ...

    def figures(self, t: CycleTimes, compute_ns: int, end: int) -> TimingFigures:
        """Cycle k's timing figures for the telemetry."""
        ...

    def next_cycle(self, k: int, mon: DeadlineMonitor) -> int:
        """The index of the next cycle to run after cycle k."""
        ...


def _no_reply(
    k: int, period: float, nodes: list[int], value: float, limit: float, msg: str
) -> Trip:
    return Trip(
        k, k * period, TripKind.NO_REPLY, None, nodes[0] if nodes else None, value, limit, msg
    )


class LockstepPacer:
    """SYNC_{k+1} right after RPDO_k; the monitor judges the modelled compute time."""

    judge = Judge.MODELLED_COMPUTE

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.period = period_ns * 1e-9

    def first_cycle(self, last_sync_ns: int) -> CycleTimes:
        a = clock()
        return CycleTimes(a, a, a)

    def open_cycle(self, k: int, m: Master) -> CycleTimes | Trip:
        a = clock()
        m.sync()
        m.flush()  # RPDO_{k-1} and SYNC_k: one datagram per bus (the burst opened below)
        if not m.collect():
            nodes, rt = m.missing_nodes(), m.reply_timeout
            return _no_reply(
                k,
                self.period,
                nodes,
                rt,
                rt,
                f"no TPDO from node(s) {nodes} for SYNC of cycle {k} within "
                f"{rt:.1f} s at t = {k * self.period:.4f} s",
            )
        m.heartbeat()
        m.begin_burst()  # the step's RPDO_k waits for SYNC_{k+1} (any wait flushes it)
        return CycleTimes(a, a, a, clock() - a)

    def spend(self, extra_ns: int) -> None:
        """Nothing: in lockstep the overrun is modelled, judged by the monitor."""

    def record(
        self, mon: DeadlineMonitor, k: int, t: CycleTimes, compute_ns: int, end: int, injected: int
    ) -> None:
        a = t.start
        mon.record(k, a, a, compute_ns, end - a, end, modelled_ns=injected)

    def figures(self, t: CycleTimes, compute_ns: int, end: int) -> TimingFigures:
        p = self.period_ns
        return TimingFigures(0, compute_ns, end - t.start, p - compute_ns, compute_ns >= p)

    def next_cycle(self, k: int, mon: DeadlineMonitor) -> int:
        return k + 1


class RealtimePacer:
    """SYNC_k on absolute deadlines, stale feedback tolerated up to ``max_stale`` cycles
    in a row, late cycles skipped; the monitor judges the measured times."""

    judge = Judge.MEASURED

    def __init__(self, period_ns: int, busy_tail_ns: int = 50_000, max_stale: int = 3) -> None:
        self.period_ns = period_ns
        self.period = period_ns * 1e-9
        self.clock = AbsoluteClock(period_ns, busy_tail_ns)
        self.max_stale = max_stale
        self.reserve_ns = min(period_ns // 3, 150_000)  # left for compute and send
        self.deadline = 0
        self._anchor = 0  # when SYNC_1 is due (first_cycle)
        self.stale_cycles = 0  # cycles run on stale feedback, in all
        self._stale_run = 0

    def first_cycle(self, last_sync_ns: int) -> CycleTimes:
        # SYNC_1 is due one period after the enable phase's last SYNC, not a period after
        # the tracking set-up: the drives' SYNC timeout (1.5 periods) runs across the
        # transition, and starting the grid later put SYNC_1 two periods after that SYNC.
        # If the transition and cycle 0's compute end after that, SYNC_1 goes out at once
        # and the grid is anchored there (next_cycle), rather than skipping to the next
        # grid point, which would put it beyond the timeout.
        self._anchor = last_sync_ns + self.period_ns
        a = clock()
        self.deadline = a
        return CycleTimes(a, a, a)

    def open_cycle(self, k: int, m: Master) -> CycleTimes | Trip:
        deadline = self.deadline
        wake = self.clock.wait_until(deadline)
        a = clock()
        m.sync()
        if m.collect(deadline=(deadline + self.period_ns - self.reserve_ns) / 1e9):
            self._stale_run = 0
            m.heartbeat()
        else:
            self.stale_cycles += 1
            self._stale_run += 1
            run = self._stale_run
            if run > self.max_stale:
                nodes = m.missing_nodes()
                return _no_reply(
                    k,
                    self.period,
                    nodes,
                    float(run),
                    float(self.max_stale),
                    f"no TPDO from node(s) {nodes} for {run} cycles in a row "
                    f"(limit {self.max_stale}) at t = {k * self.period:.4f} s",
                )
        return CycleTimes(deadline, wake, a, clock() - a)

    def spend(self, extra_ns: int) -> None:
        """Busy-wait ``extra_ns``: the injected overrun makes the compute really late."""
        spin_until = clock() + extra_ns
        while clock() < spin_until:
            pass

    def record(
        self, mon: DeadlineMonitor, k: int, t: CycleTimes, compute_ns: int, end: int, injected: int
    ) -> None:
        if k > 0:  # cycle 0 was not paced: its command answers the enable TPDO
            mon.record(k, t.deadline, t.wake, compute_ns, end - t.start, end)

    def figures(self, t: CycleTimes, compute_ns: int, end: int) -> TimingFigures:
        due = t.deadline + self.period_ns
        return TimingFigures(t.wake - t.deadline, compute_ns, end - t.start, due - end, end > due)

    def next_cycle(self, k: int, mon: DeadlineMonitor) -> int:
        if k == 0:  # SYNC_1: one period after the enable phase's last SYNC, or now if later
            self.deadline = max(self._anchor, clock())
            self.clock.start(now_ns=self.deadline, offset_ns=0)
            return 1
        k += 1
        self.deadline, skipped = self.clock.next_deadline(clock())
        if skipped:
            mon.note_skipped(k, skipped)
            k += skipped  # skip, never catch up: the reference follows the clock
        return k
