"""Realtime mode smoke test: only what does not depend on timing. The drives' SYNC
timeout and the deadline policy are relaxed so that a loaded machine cannot end the run
early by a miss; whatever happens, the run starts, records per-cycle timing and ends
with every drive out of Operation Enabled and braked."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.apps.bench_rt import format_table, run_one
from hil.core.bus import BusSpec
from hil.core.config import RunConfig

pytestmark = pytest.mark.slow


def test_a_realtime_run_starts_records_timing_and_ends_safe(
    udp_spec: BusSpec, tmp_path: Path
) -> None:
    cfg = RunConfig(
        robot="demo2",
        buses=(str(udp_spec),),
        duration=0.5,
        record=False,
        sync_timeout_periods=1000.0,
        deadline_leaky_limit=1_000_000,
        deadline_hard_periods=1000.0,
    )
    run = run_one(cfg, "pd", False, tmp_path)
    assert run.status in (0, 3), run.message  # 3: a fault-stop (e.g. stale feedback)
    r, d = run.result, run.drives
    assert r is not None and d is not None
    dl = r.deadline
    assert dl is not None
    assert dl["mode"] == "realtime"
    assert dl["cycles"] > 0
    figs = dl["figures"]
    for key in ("wake_latency_ns", "compute_ns", "end_to_end_ns", "slack_ns"):
        assert figs[key]["p50"] <= figs[key]["p99"] <= figs[key]["max"], key
    assert 0 <= dl["misses"] <= dl["cycles"]
    for node, drive in d.drives.items():
        assert drive.state in ("SWITCH_ON_DISABLED", "FAULT"), node
        assert drive.brake is True, node
    table = format_table([run])
    assert "wake latency p99.9 µs" in table
    assert "pd rt=off" in table.splitlines()[0]
