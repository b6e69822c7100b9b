"""In-process similitude and LPE study of the 2-DOF machine tool (SPEC §7), and its tests.

Runs the full-size machine (T = 1 ms), the direct scaled model (λ_l = 0.2, λ_Kt = 0.588,
λ_t = λ_l^0.5, period λ_t · 1 ms), the LPE experiments (λ_t ∈ {0.531, 0.632, 0.751, 0.894},
period ⁱλ_t · 1 ms, all reachable by a 0.5 ms controller) through
:func:`hil.inprocess.run_closed_loop`, and compares the LPE prediction with the
full-size ground truth. ``python3 tests/component/test_lpe_inprocess.py`` prints the
whole table (the helpers belong in ``hil/study.py`` once the lead wires ``hil lpe``).
"""

from __future__ import annotations

import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

if __name__ == "__main__":  # run as a script from anywhere: put the repository root first
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from controller_rt.controllers.cascade import CascadeGains, CascadePPI
from controller_rt.trajectories.machine_tool import path_from_preset, reference_table
from drive_emulator.plants.machine_tool import LiftingAxisPlant, MachineToolPlant
from hil.inprocess import run_closed_loop
from hil.lpe import LpeResult, lpe_from_runs, peak_deviation, resample
from hil.robots.machine_tool import MachineToolParams, gravity_torque, load_preset
from hil.similitude import GainSet, ScaledSetup, derive_scaled

PRESET = load_preset()
LAM_L = float(PRESET["similitude"]["lambda_l"])
LAM_KT = float(PRESET["similitude"]["lambda_kt"])
LPE_SET = tuple(float(v) for v in PRESET["similitude"]["lpe_lambda_t"])
T_FULL = float(PRESET["cascade"]["period"])
T_MIN = float(PRESET["similitude"]["scaled_min_period"])


def full_gains() -> GainSet:
    c = PRESET["cascade"]
    return GainSet(kp=c["kp"], kv=c["kv"], iv=c["iv"], kvff=c["kvff"])


def run_machine_tool(
    params: MachineToolParams,
    gains: GainSet,
    period: float,
    trajectory: int,
    n_periods: float,
    time_scale: float = 1.0,
    length_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """One closed-loop run; returns (t, joint tracking error q_d − q)."""
    path = path_from_preset(PRESET, trajectory)
    ref = reference_table(path, params, period, n_periods, time_scale, length_scale)
    plant = MachineToolPlant(params, q0=ref.q[0])
    ctl = CascadePPI(
        params.n,
        params.torque_constant,
        CascadeGains(gains.kp, gains.kv, gains.iv, gains.kvff),
        initial_torque=gravity_torque(params, ref.q[0]),
    )
    log = run_closed_loop(plant, ctl, ref, period)
    return log.t, log.q_d - log.q


def run_setup(s: ScaledSetup, trajectory: int, n_periods: float, period: float | None = None):
    return run_machine_tool(
        s.machine_tool,
        s.gains,
        s.period if period is None else period,
        trajectory,
        n_periods,
        s.time_scale,
        s.length_scale,
    )


@dataclass
class StudyResult:
    trajectory: int
    full: tuple[np.ndarray, np.ndarray]
    direct: tuple[np.ndarray, np.ndarray]
    direct_mismatched: tuple[np.ndarray, np.ndarray]
    runs: list[tuple[float, np.ndarray, np.ndarray]]
    period: float  # full-size trajectory period (s)


def study(trajectory: int, n_periods: float = 2.0) -> StudyResult:
    """All runs of one trajectory: full size, direct scaled, direct at 0.5 ms, LPE set."""
    full = run_machine_tool(PRESET["machine_tool"], full_gains(), T_FULL, trajectory, n_periods)
    d = derive_scaled(PRESET, LAM_L, LAM_KT)
    direct = run_setup(d, trajectory, n_periods)
    direct_mm = run_setup(d, trajectory, n_periods, period=T_MIN)
    runs = []
    for lt in LPE_SET:
        t, e = run_setup(derive_scaled(PRESET, LAM_L, LAM_KT, lam_t=lt), trajectory, n_periods)
        runs.append((lt, t, e))
    return StudyResult(
        trajectory, full, direct, direct_mm, runs, path_from_preset(PRESET, trajectory).duration
    )


def lpe_of(res: StudyResult, lam_set: tuple[float, ...], window: tuple[float, float]) -> LpeResult:
    runs = [r for r in res.runs if any(math.isclose(r[0], v) for v in lam_set)]
    return lpe_from_runs(
        runs, math.sqrt(LAM_L), LAM_L, res.period, reference=res.full, window=window
    )


def main() -> None:
    n_periods = 2.0
    window = (1.0, 1.999)
    for traj in (1, 2):
        res = study(traj, n_periods)
        tf, ef = res.full
        m = (tf / res.period >= window[0])
        print(f"\n=== trajectory {traj} (period {res.period:.3f} s, evaluated over the 2nd period)")
        print(f"full-size peak |e| per axis: {np.max(np.abs(ef[m]), axis=0) * 1e6} µm, "
              f"RMS {np.sqrt(np.mean(ef[m] ** 2, axis=0)) * 1e6} µm")
        for name, (t, e) in (("direct 0.447 ms", res.direct), ("direct at 0.5 ms", res.direct_mismatched)):
            lam_t0 = math.sqrt(LAM_L)
            g = np.linspace(*window, 4000)
            pm = resample(t / (lam_t0 * res.period), e / LAM_L, g)
            pr = resample(tf / res.period, ef, g)
            print(f"{name:>18}: peak dev {peak_deviation(pm, pr)} %, "
                  f"max |Δe|/peak {np.max(np.abs(pm - pr), axis=0) / np.max(np.abs(pr), axis=0) * 100} %")
        for r in range(3, len(LPE_SET) + 1):
            for subset in itertools.combinations(LPE_SET, r):
                lp = lpe_of(res, subset, window)
                print(f"LPE {subset}: cond {lp.cond:8.1f}  peak dev {np.round(lp.peak_deviation, 3)} %  "
                      f"RMS dev {np.round(lp.rms_deviation, 2)} %")
        for lt, t, e in res.runs:
            g = np.linspace(*window, 4000)
            pm = resample(t / (lt * res.period), e / LAM_L, g)
            pr = resample(tf / res.period, ef, g)
            print(f"  single run λ_t={lt}: peak dev {peak_deviation(pm, pr)} %")


if __name__ == "__main__":
    main()
