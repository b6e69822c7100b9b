"""The fault campaign end to end: two real processes per run over udp_multicast, lockstep
(deterministic), judged by hil.apps.campaign. Every trip path ends in its documented state,
every fault class the default campaign expects to be detected is detected within its
bound, and a run without faults never trips."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.apps.campaign.report import format_table
from hil.apps.campaign.runner import CAMPAIGN_DEFAULTS, run_campaign, run_entry
from hil.apps.run import launch
from hil.core.bus import BusSpec
from hil.core.config import LoadStep, RunConfig
from hil.core.faults.schedule import Fault, default_campaign_path, load_schedule
from hil.core.reports import EmulatorReport

pytestmark = pytest.mark.slow


def base(spec: BusSpec | None = None, **kw: object) -> RunConfig:
    kw.setdefault("record", False)
    kw.setdefault("duration", 0.3)
    buses = (str(spec),) if spec is not None else ("auto",)
    return RunConfig(robot="demo2", buses=buses, **kw)  # type: ignore[arg-type]


def entry(name: str) -> Fault:
    return load_schedule(default_campaign_path()).single(name).faults[0]


def assert_safe(drives: EmulatorReport) -> None:
    for node, d in drives.drives.items():
        assert d.state in ("FAULT", "SWITCH_ON_DISABLED"), node
        assert d.brake is True, node


@pytest.mark.parametrize(
    ("name", "kind", "node", "states"),
    [
        # encoder jump of 10 mm > the 5 mm window for the 5 ms timeout
        ("encoder_jump", "following_error", 1, {"1": "SWITCH_ON_DISABLED"}),
        # the master waits reply_timeout for the lost TPDO, then fault-stops; the drives
        # meanwhile lose the master heartbeat (3 s in the campaign) and fault on their own
        ("tpdo_loss", "no_reply", 1, {}),
        # injected 1.5 ms of compute at cycle 300 > the hard limit of 2 periods
        ("controller_overrun", "deadline", None, {"1": "SWITCH_ON_DISABLED"}),
        # RPDO timeout (EMCY 0x8250) -> 0x6007 fault reaction -> the master sees FAULT
        ("rpdo_burst_loss", "drive_fault", 1, {"1": "FAULT", "2": "SWITCH_ON_DISABLED"}),
    ],
)
def test_each_trip_path_ends_in_its_documented_state(
    name: str, kind: str, node: int | None, states: dict[str, str], tmp_path: Path
) -> None:
    r = run_entry(entry(name), base(**CAMPAIGN_DEFAULTS), "default", tmp_path)
    assert r.status == 3, r.problems
    assert r.detected and r.matches, (r.problems, r.reaction)
    assert r.reaction.startswith(f"fault-stop {kind}:")
    if node is not None:
        assert f"node {node}" in r.reaction
    for n, s in states.items():
        assert r.final_states[n] == s
    assert "OPERATION_ENABLED" not in r.final_states.values()
    assert all(r.brakes.values()) and len(r.brakes) == 2


def test_torque_saturation_trips_when_the_window_lets_the_axis_go(
    udp_spec: BusSpec, tmp_path: Path
) -> None:
    # 5 kN on the vertical axis is more than the 6 N·m motor holds; with a 1 m window
    # the following error never trips, so the persistent saturation (100 ms) must
    cfg = base(
        udp_spec, duration=0.6, load_step=LoadStep(0.2, 1, -5000.0), following_error_window=1.0
    )
    out = launch(cfg, tmp_path)
    assert out.status == 3
    assert out.result is not None and out.drives is not None
    trip = out.result.trip
    assert trip.kind == "torque_saturation" and trip.node == 2
    assert trip.limit == pytest.approx(6.0)
    # held at the limit for 200 cycles after the step at cycle 400
    assert trip.cycle >= 400 + 200
    assert_safe(out.drives)


def test_a_run_without_faults_never_trips_and_is_recorded_to_the_end(
    udp_spec: BusSpec, tmp_path: Path
) -> None:
    out = launch(base(udp_spec, duration=0.5, record=True), tmp_path)
    assert out.status == 0, out.message
    r, d = out.result, out.drives
    assert r is not None and d is not None
    assert r.trip is None and r.emcy == [] and r.injections == []
    for drive in d.drives.values():
        assert drive.missed_rpdos == 0 and drive.first_missed_rpdo_t is None
        assert drive.emcy == []
    assert_safe(d)
    assert r.recorder.lost == 0


def test_the_default_campaign_detects_every_fault_class_it_expects_to(tmp_path: Path) -> None:
    sched = load_schedule(default_campaign_path())
    expected = [f.name for f in sched.faults if f.expect.detected]
    # every entry is scheduled in cycles: none is left out as wall-clock dependent
    only = [*expected, "rpdo_duplicate", "rpdo_bit_flip"]
    cfg = base(duration=0.5, **CAMPAIGN_DEFAULTS)
    c = run_campaign(sched, "default", cfg, tmp_path, only, workers=2)
    table = format_table(c)
    rows = {r.name: r for r in c.rows}
    assert set(rows) == set(only)
    for name in only:
        r = rows[name]
        assert r.injected, (name, table)
        assert r.matches, (name, r.problems, table)
        assert r.detected == (name not in ("rpdo_duplicate", "rpdo_bit_flip")), name
    det, inj = c.coverage
    assert det == inj == len(only) - 2
    assert table.splitlines()[-1] == (
        f"coverage: {len(only)} of {len(only)} entries as expected; "
        f"detected {det} of the {inj} injections expected to be detected"
    )
    # latencies in SYNC cycles, deterministic in lockstep
    # the first sign of a lost RPDO is the drive's missed-RPDO count at the next SYNC;
    # the RPDO timeout (1 ms event timer) follows at SYNC_k+3
    assert rows["rpdo_burst_loss"].latency_cycles == 1
    assert "EMCY 0x8250 node 1 at master" in rows["rpdo_burst_loss"].detected_by
    assert rows["rpdo_too_short"].latency_cycles == 1  # length error at the next SYNC
    assert rows["encoder_jump"].latency_cycles == 9  # following-error timeout
    assert rows["kill_controller"].latency_clock == "wall"
