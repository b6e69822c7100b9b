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


def back_to_normal_priority(who: str) -> None:
    """Leave ``SCHED_IDLE`` for the calling thread (Linux policies are per thread): a
    helper that is finishing (draining, writing its summary) must not starve behind
    a busy machine once the run it served is over. Logged once per call."""
    policy = getattr(os, "SCHED_IDLE", None)
    if policy is None or os.sched_getscheduler(0) != policy:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        log.warning("%s: could not leave SCHED_IDLE to finish (%s)", who, exc)
        return
    log.info("%s: finishing at normal priority", who)
