"""In-process similitude and LPE study of the 2-DOF machine tool (docs/design.md §7), and its tests.

Runs the full-size machine (T = 1 ms), the direct scaled model (λ_l = 0.2, λ_Kt = 0.588,
λ_t = λ_l^0.5, period λ_t · 1 ms), the LPE experiments (λ_t ∈ {0.531, 0.632, 0.751, 0.894},
period ⁱλ_t · 1 ms, all reachable by a 0.5 ms controller) through
:func:`hil.apps.inprocess.run_closed_loop`, and compares the LPE prediction with the
full-size ground truth. ``python3 tests/component/test_lpe_inprocess.py`` prints the
whole table; the helpers live in :mod:`hil.apps.lpe_study` (``hil lpe`` runs the same study
over the wire).
"""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pytest

if __name__ == "__main__":  # run as a script from anywhere: put the repository root first
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from controller_rt.trajectories.machine_tool import path_from_preset
from hil.apps.lpe_study import (
    LAM_KT,
    LAM_L,
    LPE_SET,
    PRESET,
    T_FULL,
    T_MIN,
    envelope,
    full_gains,
    lifting_run,
    lpe_of,
    run_machine_tool,
    run_setup,
    study,
)
from hil.core.lpe import peak_deviation, resample, rms_deviation
from hil.core.similitude import (
    GainSet,
    cascade_root_modulus,
    critical_period,
    derive_scaled,
    lifting_linear_axis,
    machine_tool_linear_axis,
)

# ------------------------------------------------------------------ tests


def test_direct_scaled_run_reproduces_the_full_size_error():
    n_periods = 0.35  # the first edges of trajectory 1, both axes moving
    tf, ef = run_machine_tool(PRESET["machine_tool"], full_gains(), T_FULL, 1, n_periods)
    d = derive_scaled(PRESET, LAM_L, LAM_KT)
    ts, es = run_setup(d, 1, n_periods)
    assert len(ts) == len(tf)
    np.testing.assert_allclose(ts / d.lam_t, tf, rtol=1e-12, atol=1e-12)
    peak = np.max(np.abs(ef), axis=0)
    assert np.all(peak > 1e-5)  # a real tracking error, tens of µm
    dev = np.max(np.abs(es / LAM_L - ef), axis=0) / peak
    assert np.all(dev < 0.01), dev
    # the scaled controller at its fastest 0.5 ms period (mismatch 1.118) does not
    ts5, es5 = run_setup(d, 1, n_periods, period=T_MIN)
    g = np.linspace(0.0, 0.999 * n_periods, 3000)
    mm = resample(ts5 / (d.lam_t * path_from_preset(PRESET, 1).duration), es5 / LAM_L, g)
    ref = resample(tf / path_from_preset(PRESET, 1).duration, ef, g)
    assert np.all(np.max(np.abs(mm - ref), axis=0) / peak > 0.01)


@pytest.mark.slow
def test_lpe_predicts_the_full_size_peak_error_within_5_percent():
    n_periods = 0.5  # dwell, two edges and two key points of the rectangle
    res = study(2, n_periods)
    window = (0.0, 0.999 * n_periods)
    lp = lpe_of(res, LPE_SET, window)
    assert np.all(lp.peak_deviation < 5.0), lp.peak_deviation
    assert np.all(lp.rms_deviation < 5.0), lp.rms_deviation
    # better than the best single mismatched run mapped directly
    lt, t, e = res.runs[0]
    single = resample(t / (lt * res.period), e / LAM_L, lp.grid)
    assert np.all(lp.peak_deviation < peak_deviation(single, lp.reference))


def test_mismatch_loses_stability_where_the_largest_root_crosses_one():
    d = derive_scaled(PRESET, LAM_L, LAM_KT)
    ax = lifting_linear_axis(d.lifting_axis)
    Tc = critical_period(ax, d.gains)
    # the direct scaled model cannot run its 0.447 ms period; beyond this one it diverges
    assert Tc > T_MIN > d.period
    n, w = 1500, 20  # w spans more than one oscillation of the critical pair (13 cycles)
    for f in (0.9, 0.97, 1.01, 1.03, 1.1):
        T = f * Tc
        rho = cascade_root_modulus(ax, d.gains, T)
        e, tau = lifting_run(d, T, n)
        env = envelope(e, w)
        diverged = env[-1] > env[0]
        assert diverged == (rho > 1.0), (f, rho, env[[0, -1]])
        if f in (0.9, 1.1):
            continue
        # near the limit, in the linear regime (torque unsaturated, above round-off), the
        # envelope grows or decays at the rate of the largest root
        sat = np.nonzero(np.abs(tau) >= 0.999 * d.lifting_axis.max_torque)[0]
        last = (sat[0] // w if sat.size else len(env)) - 1
        idx = np.arange(2, last)
        idx = idx[env[idx] > 1e-13]
        assert idx.size >= 2
        slope = np.polyfit(idx * float(w), np.log(env[idx]), 1)[0]
        assert slope == pytest.approx(math.log(rho), rel=0.1), (f, slope, math.log(rho))


def _fmt(v: np.ndarray, digits: int = 2) -> str:
    return " / ".join(f"{x:.{digits}f}" for x in np.atleast_1d(v))


def main(argv: list[str] | None = None) -> None:
    """Print the LPE study table (the figures of the report)."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=float, default=2.0, help="trajectory periods per run")
    ap.add_argument("--noise", type=float, default=0.0, help="position noise σ, full-size m")
    args = ap.parse_args(argv)
    d = derive_scaled(PRESET, LAM_L, LAM_KT)
    full_ax = machine_tool_linear_axis(PRESET["machine_tool"])
    small_ax = machine_tool_linear_axis(d.machine_tool)
    lift_ax = lifting_linear_axis(d.lifting_axis)
    print(f"λ_l = {LAM_L}, λ_Kt = {LAM_KT}, λ_n = {d.lam_n:g}, direct λ_t = {d.lam_t:.4f}")
    print(f"scaled direct gains: {d.gains}, period {d.period * 1e3:.4f} ms")
    print("largest root modulus, machine-tool axis at home:")
    rho_full = cascade_root_modulus(full_ax, full_gains(), T_FULL)
    print(f"  full size T = 1 ms:            {rho_full:.5f}")
    print(
        f"  scaled, direct period:         {cascade_root_modulus(small_ax, d.gains, d.period):.5f}"
    )
    print(
        f"  scaled, 0.5 ms (mismatch {T_MIN / d.period:.3f}): "
        f"{cascade_root_modulus(small_ax, d.gains, T_MIN):.5f}"
    )
    for name, ax in (("machine-tool axis", small_ax), ("lifting axis", lift_ax)):
        tc = critical_period(ax, d.gains)
        print(
            f"  scaled {name}: stability lost at T = {tc * 1e3:.4f} ms "
            f"(mismatch {tc / d.period:.3f})"
        )
    full_hg = GainSet(
        float(PRESET["cascade"]["kp_high"]),
        *[float(PRESET["cascade"][k]) for k in ("kv", "iv", "kvff")],
    )
    print(
        f"  high-gain K_p = {full_hg.kp:g}: full size T = 1 ms ρ = "
        f"{cascade_root_modulus(full_ax, full_hg, T_FULL):.4f}, "
        f"critical period {critical_period(full_ax, full_hg) * 1e3:.4f} ms"
    )
    window = (
        (args.periods - 1.0, args.periods - 1e-3)
        if args.periods >= 1
        else (0.0, 0.999 * args.periods)
    )
    for traj in (1, 2):
        res = study(traj, args.periods, args.noise)
        tf, ef = res.full
        g = np.linspace(*window, 4000)
        ref = resample(tf / res.period, ef, g)
        print(
            f"\n=== trajectory {traj}: period {res.period:.3f} s, window {window} periods, "
            f"noise σ = {args.noise * 1e6:g} µm"
        )
        print(
            f"full-size peak |e| = {_fmt(np.max(np.abs(ref), axis=0) * 1e6)} µm, "
            f"RMS = {_fmt(np.sqrt(np.mean(ref**2, axis=0)) * 1e6)} µm (axis 1 / axis 2)"
        )
        lam_t0 = math.sqrt(LAM_L)
        for name, (t, e) in (
            ("direct, 0.447 ms", res.direct),
            ("direct, 0.5 ms", res.direct_mismatched),
        ):
            pm = resample(t / (lam_t0 * res.period), e / LAM_L, g)
            print(
                f"{name:>22}: peak dev {_fmt(peak_deviation(pm, ref), 4)} %, "
                f"RMS dev {_fmt(rms_deviation(pm, ref), 4)} %"
            )
        for lt, t, e in res.runs:
            pm = resample(t / (lt * res.period), e / LAM_L, g)
            print(
                f"{'single λ_t = ' + str(lt):>22}: peak dev {_fmt(peak_deviation(pm, ref))} %, "
                f"RMS dev {_fmt(rms_deviation(pm, ref))} %"
            )
        for r in range(3, len(LPE_SET) + 1):
            for subset in itertools.combinations(LPE_SET, r):
                lp = lpe_of(res, subset, window)
                print(
                    f"LPE {subset!s:>28}: cond {lp.cond:6.1f}, peak dev "
                    f"{_fmt(lp.peak_deviation, 3)} %, RMS dev {_fmt(lp.rms_deviation, 3)} %"
                )


if __name__ == "__main__":
    main()
