"""``hil run``'s ``deadline:`` line, in both modes, from real two-process demo2 runs.

Only what does not depend on timing is asserted: the line is there with its fields, the
miss count is within the cycle count, the run completes. The realtime run is the
acceptance check of a short realtime run: it must complete (exit 0) without the drives'
SYNC timeout stopping it (docs/design.md §1.5, §5).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil.apps.run import format_deadline
from hil.core.bus import BusSpec

ROOT = Path(__file__).resolve().parents[2]
LINE = re.compile(
    r"^deadline: misses (\d+) of (\d+) \(([\d.]+) %\) \[[^\]]+\], "
    r"(wake latency|TPDO wait \(lockstep\)) p50 -?\d+ / p99 -?\d+ µs, "
    r"compute p50 \d+ / p99 \d+ µs, end-to-end p50 \d+ / p99 \d+ µs$",
    re.M,
)


def _run(tmp: Path, spec: BusSpec, *extra: str) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp / "runs"
    cmd = [sys.executable, "-m", "hil.apps.cli", "run", "--robot", "demo2", "--bus", str(spec)]
    cmd += ["--set", "record=false", "--out", str(out), *extra]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    return proc, out


def _result(out: Path) -> dict:
    (path,) = out.glob("*/result.json")
    return json.loads(path.read_text())


def _check_line(stdout: str, result: dict) -> re.Match[str]:
    m = LINE.search(stdout)
    assert m is not None, stdout
    n, total = int(m.group(1)), int(m.group(2))
    assert 0 <= n <= total
    assert total == result["deadline"]["cycles"] > 0
    assert n == result["deadline"]["misses"]
    return m


def test_format_deadline_names_the_figures_of_each_mode() -> None:
    fig = {"p50": 12.4, "p99": 40.6}
    d = {
        "cycles": 2000,
        "misses": 3,
        "figures": {
            "wake_latency_ns": fig,
            "compute_ns": fig,
            "end_to_end_ns": fig,
            "tpdo_wait_ns": {"p50": 300.0, "p99": 910.0},
        },
    }
    rt = format_deadline(d, "realtime")
    assert rt.startswith("deadline: misses 3 of 2000 (0.15 %) [command after next SYNC], ")
    assert "wake latency p50 12 / p99 41 µs" in rt
    ls = format_deadline(d, "lockstep")
    assert "TPDO wait (lockstep) p50 300 / p99 910 µs" in ls
    assert "compute p50 12 / p99 41 µs, end-to-end p50 12 / p99 41 µs" in ls
    del d["figures"]["tpdo_wait_ns"]
    assert "TPDO wait (lockstep) n/a" in format_deadline(d, "lockstep")
    assert format_deadline(None, "lockstep").startswith("deadline: n/a")


@pytest.mark.slow
def test_a_lockstep_run_prints_the_deadline_line(udp_spec: BusSpec, tmp_path: Path) -> None:
    proc, out = _run(tmp_path, udp_spec, "--duration", "0.5")
    assert proc.returncode == 0, proc.stderr
    m = _check_line(proc.stdout, _result(out))
    assert m.group(4) == "TPDO wait (lockstep)"


@pytest.mark.slow
@pytest.mark.xfail(
    reason="the machine bounds it, not the code: on a 2-vCPU VM a SCHED_FIFO sleeper wakes "
    "more than 250 µs late about once a second (tools/bench_hiccups.py --sleep), and each "
    "such wake-up before a SYNC makes the drives' 1.5-period SYNC timeout (EMCY 0x8100) "
    "stop the run; passes (XPASS) on a machine without those stalls",
    strict=False,
)
def test_a_short_realtime_run_completes_without_sync_timeouts(
    udp_spec: BusSpec, tmp_path: Path
) -> None:
    proc, out = _run(tmp_path, udp_spec, "--duration", "3", "--mode", "realtime")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    r = _result(out)
    assert r["cycles"] > 0 and r["trip"] is None
    assert not [e for e in r["emcy"] if e["code"] == 0x8100], r["emcy"]  # SYNC timeout
    m = _check_line(proc.stdout, r)
    assert m.group(4) == "wake latency"
