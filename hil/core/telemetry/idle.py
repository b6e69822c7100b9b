"""Lowest CPU priority for the telemetry helper processes (forwarders, recorder).

They must never take a core from the servo loops: under ``SCHED_IDLE`` the kernel runs
them only when no normal task wants the CPU (a recorded lockstep run got 44 % faster
with the recorder and forwarders there, docs/design.md §10). Asking needs no privilege
on Linux; where it is refused (other systems, seccomp) the process goes on at normal
priority, ``nice`` raised instead. Either outcome is logged once.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def run_at_idle_priority(who: str) -> bool:
    """Put this process under ``SCHED_IDLE``; True if granted (logged either way)."""
    policy = getattr(os, "SCHED_IDLE", None)
    if policy is None or not hasattr(os, "sched_setscheduler"):
        log.warning("%s: SCHED_IDLE is not available on this system; normal priority", who)
        return False
    try:
        os.sched_setscheduler(0, policy, os.sched_param(0))
    except OSError as exc:
        try:
            os.nice(10)
        except OSError as exc2:
            log.warning("%s: SCHED_IDLE refused (%s) and nice refused (%s)", who, exc, exc2)
            return False
        log.warning("%s: SCHED_IDLE refused (%s); running at nice +10 instead", who, exc)
        return False
    log.info("%s: running under SCHED_IDLE (pid %d)", who, os.getpid())
    return True


def _set_all_threads(policy: int) -> None:
    """Scheduling policy of every thread of this process (Linux policies are per thread;
    Zenoh's threads were started under the policy of the thread that opened the session)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), policy, os.sched_param(0))
        except ProcessLookupError:  # a thread that ended meanwhile
            continue


def back_to_normal_priority(who: str) -> None:
    """Leave ``SCHED_IDLE`` (every thread): a helper that is finishing (draining,
    writing its summary) must not starve behind a busy machine once the run it served
    is over. Logged."""
    policy = getattr(os, "SCHED_IDLE", None)
    if policy is None or os.sched_getscheduler(0) != policy:
        return
    try:
        _set_all_threads(os.SCHED_OTHER)
    except OSError as exc:
        log.warning("%s: could not leave SCHED_IDLE to finish (%s)", who, exc)
        return
    log.info("%s: finishing at normal priority", who)


class IdleUnlessBehind:
    """``SCHED_IDLE`` while a helper keeps up; normal priority while it falls behind.

    Under ``SCHED_IDLE`` a helper runs only on idle CPU: on a machine with none (other
    jobs) it would stall until its buffer overflows and samples are lost. ``update``
    takes the backlog (any unit) each loop: above ``high`` every thread goes back to
    ``SCHED_OTHER``, below ``low`` back to ``SCHED_IDLE``. The first switch is logged,
    every switch counted (:attr:`boosts`).
    """

    def __init__(self, who: str, high: float, low: float, idle: bool) -> None:
        self.who = who
        self.high = high
        self.low = low
        self.idle = idle  # run_at_idle_priority's result: nothing to do if refused
        self.active = idle
        self.boosts = 0

    def update(self, backlog: float) -> None:
        if not self.active:
            return
        if self.idle and backlog > self.high:
            self._switch(os.SCHED_OTHER, backlog)
            self.idle = False
            self.boosts += 1
        elif not self.idle and backlog < self.low:
            self._switch(os.SCHED_IDLE, backlog)
            self.idle = True

    def stop(self) -> None:
        """No more switching (the helper is finishing)."""
        self.active = False

    def _switch(self, policy: int, backlog: float) -> None:
        try:
            _set_all_threads(policy)
        except OSError as exc:
            log.warning("%s: priority switch refused (%s); staying as is", self.who, exc)
            self.active = False
            return
        if self.boosts == 0:
            log.info(
                "%s: backlog %.3g above %.3g: normal priority until it is below %.3g "
                "(further switches are counted, not logged)",
                self.who,
                backlog,
                self.high,
                self.low,
            )


def wake_helper(pid: int, who: str) -> None:
    """Move helper ``pid``'s main thread out of ``SCHED_IDLE`` (from its parent, before
    waiting for it to finish): on a machine with no idle CPU an idle-class process may
    not run at all, so it could not even notice that it should finish. Its main thread
    then moves its other threads (:func:`back_to_normal_priority`)."""
    policy = getattr(os, "SCHED_IDLE", None)
    if policy is None:
        return
    try:
        if os.sched_getscheduler(pid) == policy:
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
    except ProcessLookupError:
        return  # already gone
    except OSError as exc:
        log.warning("%s (pid %d): could not lift SCHED_IDLE to let it finish (%s)", who, pid, exc)
