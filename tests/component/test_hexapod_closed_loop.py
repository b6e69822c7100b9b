"""Every hexapod controller closes the loop on the true plant (hil.apps.inprocess).

Short runs (1 s) of the docs/design.md §4 scenarios through ``run_closed_loop`` with the one-cycle
torque delay: each controller must keep the error bounded and finite and stay within the
motor torque limit, and the unknown payload must hurt FF-PD at least as much as FF-MRAC.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller_rt.controllers.common import NominalModel
from controller_rt.controllers.mrac import MRAC
from controller_rt.controllers.registry import make_controller
from hil.apps.inprocess import run_closed_loop
from hil.apps.study_inprocess import PERIOD, Case, build_case, payload_switcher, run_case

DURATION = 1.0


@pytest.fixture(scope="module")
def mistral_case() -> Case:
    return build_case("mistral_nominal", DURATION)


@pytest.fixture(scope="module")
def foehn_case() -> Case:
    return build_case("foehn_nominal", DURATION)


def _check_run(case: Case, name: str, bound_um: float) -> None:
    res, lg = run_case(case, name, NominalModel(case.model), cartesian=False)
    e = lg.q_d - lg.q
    assert np.all(np.isfinite(e)) and np.all(np.isfinite(lg.torque))
    assert res.stable, res.note
    # bounded tracking: every leg within the bound over the whole run …
    assert res.max_e_um < bound_um, (name, res.max_e_um)
    # … the torque under the motor limit (not saturated) …
    assert res.peak_torque < 0.9 * case.plant.max_torque[0]
    # … and no exponential growth: the last 0.2 s within 1.5× the 0.2 s before it
    tail = np.max(np.abs(e[-400:]))
    before = np.max(np.abs(e[-800:-400]))
    assert tail <= 1.5 * before, (name, tail, before)


# max |e| bounds (µm) for a 1 s run, about 3× what seed 0 gives: loose enough for
# seeds, tight enough that a loop that rings or drifts fails. The computed-torque SMC is
# far softer than the others with its published gains (λ = 30 1/s, K = 1.4 m/s²) and
# sticks on the unmodelled stiction on MISTRAL, hence its own bound.
MISTRAL = {
    "afbsmc": 40.0,
    "ffsmc": 40.0,
    "ffpd": 150.0,
    "ffmrac": 150.0,
    "mrac": 600.0,
    "smc": 20000.0,
}
FOEHN = {"ffmrac": 100.0, "ffpd": 100.0, "mrac": 400.0, "smc": 2000.0}


@pytest.mark.parametrize("name", sorted(MISTRAL))
def test_mistral_closed_loop(name: str, mistral_case: Case) -> None:
    _check_run(mistral_case, name, MISTRAL[name])


@pytest.mark.parametrize("name", sorted(FOEHN))
def test_foehn_closed_loop(name: str, foehn_case: Case) -> None:
    _check_run(foehn_case, name, FOEHN[name])


def test_unknown_payload_hurts_ffpd_more_than_ffmrac() -> None:
    case = build_case("foehn_payload_200", DURATION)
    nom = NominalModel(case.model)
    pd, _ = run_case(case, "ffpd", nom, cartesian=False)
    mr, _ = run_case(case, "ffmrac", nom, cartesian=False)
    base = build_case("foehn_nominal", DURATION)
    pd0, _ = run_case(base, "ffpd", NominalModel(base.model), cartesian=False)
    assert pd.rmse_q_um > 1.5 * pd0.rmse_q_um  # the payload is a real disturbance
    assert pd.rmse_q_um >= mr.rmse_q_um


def test_ffmrac_gains_adapt_towards_stiffer_under_payload() -> None:
    case = build_case("foehn_payload_200", DURATION)

    c = make_controller("ffmrac", NominalModel(case.model), PERIOD)
    assert isinstance(c, MRAC)
    lg = run_closed_loop(
        case.plant, c, case.ref, PERIOD, on_cycle=payload_switcher(case.scenario, PERIOD)
    )
    # sustained sag under the unknown weight (every leg, the heave mode): Ω eᵀ grows K_p
    # along the sag direction u (with e in mm, docs/design.md §3); the projection then
    # trades diagonal for that direction, so the trace alone need not grow
    u = np.mean(lg.q_d[-400:] - lg.q[-400:], axis=0)
    u /= np.linalg.norm(u)
    assert u @ c.Kp @ u > 1.5 * 8550.0
    assert np.linalg.norm(c.Kp) <= 10920.0 * np.sqrt(6)
