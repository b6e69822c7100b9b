"""The LPE study over the wire (docs/design.md §7): a reduced ``hil lpe`` of real two-process runs.

``hil lpe`` on trajectory 2 (the rectangle), 0.1 trajectory period (the dwell and the
first edge, both axes moving): the full-size reference, the direct scaled run and three
LPE experiments, each a two-process run recorded to MCAP; the LPE is then recomputed
here from the recordings and from the controller's samples.npz of the same runs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.apps import lpe_study as ls
from hil.apps.cli import main
from hil.core.robots.machine_tool_preset import Scale, load_machine_tool_run, scaled_preset_text

N_PERIODS = 0.1
LAM_SET = (0.531, 0.751, 0.894)


def test_scaled_preset_resolves_to_derive_scaled(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(scaled_preset_text(2, Scale(ls.LAM_L, ls.LAM_KT, 0.632)))
    run = load_machine_tool_run(path)
    d = ls.derive_scaled(ls.PRESET, ls.LAM_L, ls.LAM_KT, lam_t=0.632)
    assert run.machine_tool == d.machine_tool and run.gains == d.gains
    assert run.period == pytest.approx(632e-6, rel=1e-12)
    assert (run.time_scale, run.length_scale) == (0.632, ls.LAM_L)
    # the plant starts on the first key point of the rectangle, scaled by λ_l
    ref = ls.reference_table(
        ls.path_from_preset(ls.PRESET, 2), d.machine_tool, run.period, 0.01, 0.632, ls.LAM_L
    )
    np.testing.assert_allclose(run.q0, ref.q[0], atol=1e-12)
    assert [s.period * 1e6 for s in ls.plan_runs((2,), LAM_SET)] == pytest.approx(
        [1000, 447, 531, 751, 894]
    )


@pytest.mark.slow
def test_lpe_over_the_wire_from_the_recordings(tmp_path, capsys):
    argv = ["lpe", "--trajectory", "2", "--periods", str(N_PERIODS), "--out", str(tmp_path)]
    assert main([*argv, "--lambda-t", ",".join(map(str, LAM_SET)), "--workers", "2"]) == 0
    table = capsys.readouterr().out
    assert "LPE λ_t 0.531, 0.751, 0.894" in table and "direct, 447 µs" in table
    assert (tmp_path / "lpe_trajectory2.png").stat().st_size > 10_000
    specs = ls.plan_runs((2,), LAM_SET)
    dirs = {s.name: tmp_path / s.name for s in specs}
    for s in specs:  # every run recorded through the telemetry path
        assert (dirs[s.name] / "run.mcap").stat().st_size > 0
    res = ls.wire_study(specs, dirs, source="mcap")[2]
    lp = res.lpe
    assert lp.reference is not None and lp.peak_deviation is not None
    assert lp.rms_deviation is not None
    # a real tracking error to predict: tens of µm on both axes
    assert np.all(np.max(np.abs(lp.reference), axis=0) > 20e-6)
    # measured here: peak 0.37 / 0.64 %, RMS 0.98 / 1.10 %, cond 194.7; bounds with margin
    assert np.all(lp.peak_deviation < 3.0), lp.peak_deviation
    assert np.all(lp.rms_deviation < 6.0), lp.rms_deviation
    assert lp.cond == pytest.approx(np.linalg.cond(lp.A)) and lp.cond > 10
    np.testing.assert_allclose(lp.mismatch, np.array(LAM_SET) / math.sqrt(ls.LAM_L))
    # the recordings hold what the controller logged: the same LPE from samples.npz
    again = ls.wire_study(specs, dirs, source="samples")[2].lpe
    np.testing.assert_allclose(again.prediction, lp.prediction, rtol=0, atol=1e-12)
    assert again.peak_deviation is not None
    np.testing.assert_allclose(again.peak_deviation, lp.peak_deviation, atol=1e-9)
    # the direct scaled run at 447 µs maps onto the reference too
    assert np.all(res.direct["direct"].peak_deviation < 3.0)


@pytest.mark.slow
def test_lifting_axis_loses_stability_over_the_wire_past_the_critical_period(tmp_path):
    # the scaled lifting axis with the direct gains, either side of the computed 829.4 µs
    specs = ls.plan_runs((), mismatch=True, lift_periods=(800e-6, 900e-6))
    assert [s.role for s in specs] == ["lift", "lift"]
    dirs = ls.run_all(specs, 1.0, tmp_path, workers=2)
    stable, unstable = ls.lift_outcomes(specs, dirs)
    assert stable.root_modulus < 1.0 < unstable.root_modulus
    # measured here: 7.8 µm peak over the whole rise; 6.8 mm before the trip at 0.40 s
    assert stable.trip is None and stable.peak_error < 20e-6
    assert stable.cycles == round(ls.LIFT_DURATION / 800e-6)
    assert unstable.trip is not None and "following error" in unstable.trip
    assert unstable.peak_error > 1e-3
