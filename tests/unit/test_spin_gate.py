"""SpinGate "auto": off on an oversubscribed machine, always on under a realtime policy.

A process pinned by ``rt_settings`` sees one CPU and runs under SCHED_FIFO with its peer
on another CPU; the load average counts that pinned pair itself, so judged by the load it
would spin only below a load of 1 (the drive emulator did so in every realtime run here).
Run in a subprocess, since the policy is the process's own; the load is the one input
replaced (the machine's own is whatever the suite makes it).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = r"""
import os, sys
from hil.core.transport import port
os.getloadavg = lambda: (99.0, 99.0, 99.0)  # oversubscribed, whatever the machine does
gate = port.SpinGate(mode="auto")
before = gate.open()
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
except PermissionError:
    print("refused")
    sys.exit(0)
gate = port.SpinGate(mode="auto")
after = gate.open()
off = port.SpinGate(mode="off").open()
print(before, after, off)
"""


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO on this system")
def test_auto_spins_under_sched_fifo_even_when_the_load_is_high() -> None:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60, check=True
    ).stdout.split()
    if out == ["refused"]:
        pytest.skip("SCHED_FIFO refused (needs CAP_SYS_NICE or an rtprio limit)")
    assert out == ["False", "True", "False"]
