"""The long period equivalent (LPE): predict the full-size tracking error from scaled runs.

docs/design.md §7. A scaled model that cannot run its controller at the direct period λ_t T is run
in ξ ≥ 3 experiments, experiment i at a time ratio ⁱλ_t equal to its achievable period
ratio. In normalised time (t / trajectory period) and mapped to full-size units (positions
divided by λ_l) the tracking error decomposes into parts that scale as m⁰ (command and
inertia), m¹ (viscous friction) and m² (gravity and Coulomb friction) in the mismatch
level m_i = ⁱλ_t / λ_t(direct). Per sample, θ* = A_λ⁺ θ_e with rows A_λ,i = [1, m_i, m_i²]
(Moore–Penrose), and the full-size error is θ_e,full = [1 1 1] θ* (m = 1).

Pure functions over arrays: :func:`lpe_from_runs` takes (λ_t, t, error) per run, exactly
what a recording provides, so ``hil lpe`` can feed it from MCAP files.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)


def design_matrix(lam_t: Sequence[float], lam_t_direct: float, order: int = 2) -> np.ndarray:
    """A_λ with rows [1, m_i, …, m_i^order], m_i = ⁱλ_t / λ_t(direct)."""
    m = np.asarray(lam_t, dtype=float) / float(lam_t_direct)
    if m.ndim != 1 or m.size < order + 1:
        raise ValueError(
            f"need at least {order + 1} experiments for an order-{order} LPE, got {m.size}"
        )
    if np.any(~np.isfinite(m)) or np.any(m <= 0):
        raise ValueError(f"mismatch levels must be finite and positive, got {m}")
    return np.vander(m, order + 1, increasing=True)


def solve_components(A: np.ndarray, theta_e: np.ndarray) -> np.ndarray:
    """θ* = A⁺ θ_e for every sample and axis: theta_e (ξ, N, n) → (order+1, N, n)."""
    th = np.asarray(theta_e, dtype=float)
    if th.shape[0] != A.shape[0]:
        raise ValueError(f"theta_e has {th.shape[0]} experiments, A_λ has {A.shape[0]} rows")
    flat = th.reshape(th.shape[0], -1)
    sol = np.linalg.pinv(A) @ flat
    return sol.reshape((A.shape[1], *th.shape[1:]))


def predict(components: np.ndarray, m: float = 1.0) -> np.ndarray:
    """Error at mismatch level m from the components: Σ_k m^k θ*_k (m = 1: full size)."""
    c = np.asarray(components, dtype=float)
    w = m ** np.arange(c.shape[0])
    return np.tensordot(w, c, axes=(0, 0))


def resample(t: np.ndarray, e: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of the (N, n) error onto ``grid`` (same time unit as t)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    if e.ndim == 1:
        e = e[:, None]
    if t.shape[0] != e.shape[0]:
        raise ValueError(f"t has {t.shape[0]} samples, the error {e.shape[0]}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("sample times must increase strictly")
    if grid[0] < t[0] - 1e-12 or grid[-1] > t[-1] + 1e-12:
        raise ValueError(f"grid [{grid[0]}, {grid[-1]}] leaves the run's span [{t[0]}, {t[-1]}]")
    return np.column_stack([np.interp(grid, t, e[:, j]) for j in range(e.shape[1])])


def peak_deviation(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per axis |max|e_pred| − max|e_ref|| / max|e_ref| in %."""
    pk_p = np.max(np.abs(pred), axis=0)
    pk_r = np.max(np.abs(ref), axis=0)
    return np.asarray(np.abs(pk_p - pk_r) / pk_r * 100.0)


def rms_deviation(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per axis RMS(e_pred − e_ref) / RMS(e_ref) in % over the samples given."""
    d = np.sqrt(np.mean((pred - ref) ** 2, axis=0))
    r = np.sqrt(np.mean(ref**2, axis=0))
    return np.asarray(d / r * 100.0)


@dataclass(frozen=True)
class LpeResult:
    """The LPE of one trajectory: inputs, components, prediction and (with a reference)
    its deviation. Times are normalised (t / trajectory period); errors in full-size units."""

    grid: np.ndarray
    mismatch: np.ndarray
    A: np.ndarray
    cond: float
    mapped: np.ndarray  # (ξ, N, n) scaled errors mapped to full size on the grid
    components: np.ndarray  # (order+1, N, n)
    prediction: np.ndarray  # (N, n)
    reference: np.ndarray | None
    peak_deviation: np.ndarray | None  # % per axis
    rms_deviation: np.ndarray | None  # % per axis


def lpe_from_runs(
    runs: Sequence[tuple[float, np.ndarray, np.ndarray]],
    lam_t_direct: float,
    error_ratio: float,
    trajectory_period: float,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    window: tuple[float, float] | None = None,
    n_grid: int | None = None,
    order: int = 2,
) -> LpeResult:
    """LPE prediction of the full-size tracking error from scaled runs.

    Args:
        runs: per experiment (ⁱλ_t, t in the run's own seconds, error (N, n) in the
            scaled model's units).
        lam_t_direct: λ_t of direct similitude (λ_l^0.5).
        error_ratio: ratio of the error quantity, λ_l for positions; errors are divided by it.
        trajectory_period: the full-size trajectory period P (s); a run's normalised time
            is t / (ⁱλ_t P).
        reference: optional full-size (t, error) to compare against (ground truth).
        window: normalised-time span to evaluate, default the span common to all runs.
        n_grid: grid points over the window; default the densest run's sample count there.
        order: polynomial order in m (2 per docs/design.md §7).
    """
    if len(runs) == 0:
        raise ValueError("no runs given")
    if not error_ratio > 0 or not trajectory_period > 0:
        raise ValueError(
            f"error_ratio {error_ratio} and trajectory_period {trajectory_period} must be > 0"
        )
    lam = [float(r[0]) for r in runs]
    A = design_matrix(lam, lam_t_direct, order)
    taus = [np.asarray(t, dtype=float) / (lt * trajectory_period) for lt, t, _ in runs]
    lo = max(tau[0] for tau in taus)
    hi = min(tau[-1] for tau in taus)
    if reference is not None:
        tau_ref = np.asarray(reference[0], dtype=float) / trajectory_period
        lo, hi = max(lo, tau_ref[0]), min(hi, tau_ref[-1])
    if window is not None:
        if window[0] < lo - 1e-12 or window[1] > hi + 1e-12:
            raise ValueError(f"window {window} leaves the common span [{lo}, {hi}]")
        lo, hi = window
    if not hi > lo:
        raise ValueError(f"the runs share no normalised-time span (from {lo} to {hi})")
    if n_grid is None:
        n_grid = max(int(np.count_nonzero((tau >= lo) & (tau <= hi))) for tau in taus)
    grid = np.linspace(lo, hi, n_grid)
    mapped = np.stack(
        [
            resample(tau, np.asarray(e) / error_ratio, grid)
            for tau, (_, _, e) in zip(taus, runs, strict=True)
        ]
    )
    comps = solve_components(A, mapped)
    pred = predict(comps)
    ref_g = pk = rms = None
    if reference is not None:
        ref_g = resample(tau_ref, reference[1], grid)
        pk = peak_deviation(pred, ref_g)
        rms = rms_deviation(pred, ref_g)
    cond = float(np.linalg.cond(A))
    logger.debug("LPE over %d runs, cond(A) = %.1f", len(runs), cond)
    return LpeResult(
        grid=grid,
        mismatch=A[:, 1].copy(),
        A=A,
        cond=cond,
        mapped=mapped,
        components=comps,
        prediction=pred,
        reference=ref_g,
        peak_deviation=pk,
        rms_deviation=rms,
    )
