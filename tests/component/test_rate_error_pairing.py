"""ė pairs like with like (docs/design.md §3, notation; §3.6a, FF-MRAC on the helicoids).

The drive's velocity is the count difference over the period, the rate at t_k − T/2. Paired
with the analytic q̇_d(t_k), ė carries (T/2)·q̈_d, and on the 1.6 Hz helicoid FF-MRAC's
adaptation turns K_p until sym(K_p) loses its positive definiteness and FF-MRAC tracks worse
than FF-PD. Paired with the reference differenced the same way (the default), K_p stays
positive definite and FF-MRAC beats FF-PD, the published order. In process, calibrated
FOEHN, the encoder hook, 5 s, seed 0.
"""

from __future__ import annotations

import numpy as np

from controller_rt.controllers.common import NominalModel
from controller_rt.controllers.mrac import MRAC
from controller_rt.controllers.registry import make_controller
from hil.apps.inprocess import run_closed_loop
from hil.apps.study_inprocess import PERIOD, build_case, encoder_quantizer

DURATION = 5.0


def test_ffmrac_adapts_on_the_helicoid_only_with_the_rates_paired() -> None:
    case = build_case("foehn_helicoid_1_6hz", DURATION, preset="foehn_calibrated")
    nom = NominalModel(case.model)
    p = case.model.params
    rmse, low_eig = {}, {}
    for name, velocity in (("ffpd", "difference"), ("ffmrac", "difference"), ("ffmrac", "instant")):
        c = make_controller(name, nom, PERIOD)
        q = encoder_quantizer(p.k_alpha, p.encoder_counts_per_rev)
        lg = run_closed_loop(case.plant, c, case.ref, PERIOD, seed=0, measure=q, velocity=velocity)
        assert c.velocity_measurement == velocity
        rmse[name, velocity] = float(np.sqrt(np.mean((lg.q_d - lg.q) ** 2)))
        if isinstance(c, MRAC):
            low_eig[velocity] = float(np.linalg.eigvalsh(0.5 * (c.Kp + c.Kp.T)).min())
    # paired: K_p near its initial 8550 I, and FF-MRAC ahead of FF-PD by more than 5 %
    # (measured 8621 N·m/m; 17.94 against 19.82 µm)
    assert low_eig["difference"] > 0.8 * 8550.0
    assert rmse["ffmrac", "difference"] < 0.95 * rmse["ffpd", "difference"]
    # skewed by (T/2) q̈_d: K_p turned indefinite and FF-MRAC behind FF-PD (−6849; 21.73 µm)
    assert low_eig["instant"] < 0.0
    assert rmse["ffmrac", "instant"] > rmse["ffpd", "difference"]
