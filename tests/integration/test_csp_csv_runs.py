"""CSP and CSV runs over the wire (docs/design.md §1.7): ``hil run --mode-of-operation``
in lockstep on hil_fast, demo2 and MISTRAL, the controller ``reference`` sending the
trajectory and the drives' cascade closing the loop.

Bounds: these 1 s runs (seed 0, lockstep) measured, given about 3x margin. Measured
(max |e| of the worst axis, RMSE_q): demo2 CSP 18.7 µm, 4.4 µm; demo2 CSV 115.5 µm,
90.2 µm; MISTRAL CSP 15.9 µm, 5.7 µm; MISTRAL CSV 90.7 µm, 164.0 µm. CSV has no position
loop: the offset the legs take while the velocity loop's integral picks up the weight at
enable stays (docs/design.md §1.7).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.apps.run import launch
from hil.core.bus import BusSpec
from hil.core.config import RunConfig

# (robot, mode, bound on max |e| of every axis, bound on RMSE_q), m
CASES = [
    ("demo2", "csp", 60e-6, 10e-6),
    ("demo2", "csv", 350e-6, 260e-6),
    ("mistral", "csp", 50e-6, 20e-6),
    ("mistral", "csv", 300e-6, 500e-6),
]


@pytest.mark.parametrize(("robot", "mode", "max_bound", "rmse_bound"), CASES)
def test_cyclic_synchronous_run_tracks_the_reference(
    robot: str, mode: str, max_bound: float, rmse_bound: float, fast_spec: BusSpec, tmp_path: Path
) -> None:
    cfg = RunConfig(
        robot=robot, mode_of_operation=mode, duration=1.0, buses=(str(fast_spec),), record=False
    )
    out = launch(cfg, tmp_path)
    assert out.status == 0, out.message
    r, d = out.result, out.drives
    assert r is not None and d is not None
    assert r.controller == "reference" and r.trip is None
    assert r.cycles >= 2000 and r.excluded_cycles == 0  # a hexapod path: its last point too
    for drive in d.drives.values():
        assert drive.missed_rpdos == 0 and drive.rpdo_length_errors == 0
        assert drive.emcy == [] and drive.state == "SWITCH_ON_DISABLED"
    assert max(r.max_abs_axis) < max_bound, r.max_abs_axis
    assert r.rmse_q < rmse_bound
    assert r.peak_torque > 0.0  # the drives' actual torque, logged from the TPDOs
