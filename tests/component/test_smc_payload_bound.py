"""The SMC payload bound and the FF-MRAC/FF-PD identity of docs/design.md §3.6a.

SMC's only restoring term beyond its boundary layer is M·K tanh(s/φ), so it holds an
unmodelled load ΔΓ only while r = max_j |(M⁻¹ΔΓ)_j| / K < 1 (tools/smc_payload_bound.py).
A 1 s in-process run on FOEHN path E must track a payload with r < 1 and leave the 5 mm
following-error window with one whose r > 1. FF-MRAC with Π = 0 must be FF-PD to the bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from controller_rt.controllers.common import NominalModel
from controller_rt.controllers.registry import make_controller
from hil.apps.inprocess import run_closed_loop
from hil.apps.study_inprocess import PERIOD, build_case, encoder_quantizer, run_case
from hil.core.robots.hexapod.params import load_hexapod_preset
from hil.core.scenarios import PayloadBody, PayloadPhase
from tools.smc_payload_bound import demand_ratio, leg_lumps, smc_gains, steel_cube

DURATION = 1.0
WINDOW = 5e-3  # m, the supervisor's following-error window (docs/design.md §3.9)


def _cube_phase(mass: float) -> PayloadPhase:
    b = steel_cube(mass)
    body = PayloadBody(f"cube_{mass:g}kg", mass, tuple(b.com), tuple(np.diag(b.inertia)))
    return PayloadPhase(0.0, (body,))


def test_smc_holds_a_payload_below_its_bound_and_not_above() -> None:
    params = load_hexapod_preset("foehn")
    _, k, _ = smc_gains()
    case = build_case("foehn_payload_100", DURATION)
    ref, sc = case.ref, case.scenario
    assert ref.pose is not None
    held, lost = {}, {}
    for mass in (20.0, 100.0):
        bodies = [steel_cube(mass), *leg_lumps(params)]
        r = float(np.max(demand_ratio(params, bodies, ref.pose, ref.qdot, ref.qddot, k)[0]))
        case.scenario = dataclasses.replace(sc, phases=(_cube_phase(mass),))
        _, lg = run_case(case, "smc", cartesian=False)
        e = float(np.max(np.abs(lg.q_d - lg.q))) if lg.q.shape[0] else np.inf
        (held if r < 1.0 else lost)[mass] = e
    # the bound separates the two: 20 kg (r = 0.39) below, 100 kg (r = 1.38) above …
    assert set(held) == {20.0} and set(lost) == {100.0}, (held, lost)
    # … and the runs agree: tracked to a fraction of a millimetre, or out of the window
    assert held[20.0] < 0.5e-3
    assert lost[100.0] > WINDOW


def test_ffmrac_without_adaptation_is_ffpd_to_the_bit() -> None:
    case = build_case("foehn_helicoid_1_3hz", DURATION, preset="foehn_calibrated")
    nom = NominalModel(case.model)
    p = case.model.params
    logs = []
    for c in (
        make_controller("ffpd", nom, PERIOD),
        make_controller("ffmrac", nom, PERIOD, pi1=0.0, pi2=0.0),
    ):
        q = encoder_quantizer(p.k_alpha, p.encoder_counts_per_rev)
        logs.append(run_closed_loop(case.plant, c, case.ref, PERIOD, seed=0, measure=q))
    assert np.array_equal(logs[0].torque, logs[1].torque)
    assert np.array_equal(logs[0].q, logs[1].q)
    # and adaptation does change the run (the check above is not vacuous)
    c = make_controller("ffmrac", nom, PERIOD)
    q = encoder_quantizer(p.k_alpha, p.encoder_counts_per_rev)
    lg = run_closed_loop(case.plant, c, case.ref, PERIOD, seed=0, measure=q)
    assert not np.array_equal(lg.torque, logs[0].torque)
