"""The drive emulator and the controller as two real processes over hil_fast, the default
bus without SocketCAN (and the full run once over python-can's udp_multicast too)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.apps.run import launch
from hil.core.bus import BusSpec
from hil.core.config import LoadStep, RunConfig


def cfg_for(spec: BusSpec, **kw: object) -> RunConfig:
    kw.setdefault("record", False)
    return RunConfig(robot="demo2", buses=(str(spec),), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("interface", ["hil_fast", "udp_multicast"])
def test_2000_cycles_reach_operation_enabled_and_track(
    interface: str, fast_spec: BusSpec, udp_spec: BusSpec, tmp_path: Path
) -> None:
    spec = fast_spec if interface == "hil_fast" else udp_spec
    out = launch(cfg_for(spec, duration=1.0), tmp_path)
    assert out.status == 0, out.message
    r, d = out.result, out.drives
    assert r is not None and d is not None
    assert r.cycles == 2000
    assert r.enable_cycles == 3
    for node in ("1", "2"):
        drive = d.drives[node]
        # every cycle of enable + run + stop reached the drive, every one with its RPDO
        assert drive.syncs == 3 + 2000 + r.stop_cycles
        assert drive.missed_rpdos == 0 and drive.rpdo_length_errors == 0
        assert drive.state == "SWITCH_ON_DISABLED" and drive.nmt == "STOPPED"
    assert d.unknown_frames == 0
    # tracking bound: a 20 Hz PD on the nominal model, 50/30 mm sinusoids
    assert r.rmse_q < 10e-6
    assert max(r.max_abs_axis) < 30e-6


def test_load_step_past_the_motor_limit_fault_stops(fast_spec: BusSpec, tmp_path: Path) -> None:
    # 5 kN down on the vertical axis: more than the 6 N·m motor can hold (3.8 kN)
    cfg = cfg_for(fast_spec, duration=2.0, load_step=LoadStep(0.5, 1, -5000.0))
    out = launch(cfg, tmp_path)
    assert out.status == 3
    r, d = out.result, out.drives
    assert r is not None and d is not None
    trip = r.trip
    assert trip.kind == "following_error" and trip.axis == 1 and trip.node == 2
    assert abs(trip.value) > cfg.following_error_window
    assert 0.5 < trip.t < 0.6  # detected within 100 ms of the step
    assert "following error" in out.message and "node 2" in out.message
    for node in ("1", "2"):
        assert d.drives[node].state != "OPERATION_ENABLED"
        assert d.drives[node].brake is True
    assert d.plant_events[0].what.startswith("load step -5000 N")


def test_two_lockstep_runs_with_the_same_seed_are_identical(
    fast_spec: BusSpec, tmp_path: Path
) -> None:
    runs = []
    for i in range(2):
        out = launch(cfg_for(fast_spec, duration=0.5, seed=7, run_id=f"det{i}"), tmp_path / str(i))
        assert out.status == 0, out.message
        runs.append(np.load(tmp_path / str(i) / "samples.npz"))
    for key in ("q", "qdot", "torque", "statusword", "q_d"):
        assert np.array_equal(runs[0][key], runs[1][key]), key
    assert runs[0]["q"].shape == (1000, 2)


def test_bad_configuration_stops_start_up_naming_the_field(tmp_path: Path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "hil.apps.cli",
            "run",
            "--robot",
            "demo2",
            "--set",
            "rate_hz=3",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "configuration: rate_hz = 3.0: expected 10 .. 20000 Hz" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "hil.apps.cli", "run", "--robot", "nosuch", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and "nosuch" in r.stderr + r.stdout
