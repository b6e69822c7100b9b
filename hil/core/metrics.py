"""Tracking-error metrics of the published experiments (docs/design.md §6).

Inputs are arrays over samples; results are in SI units (metres, radians) and the
caller formats them (µm, mdeg). The same functions serve the in-process report of a
run and the analysis of its recording, so the two cannot disagree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rmse_joint(e_q: np.ndarray) -> float:
    """RMSE_q = sqrt(1/N Σ_i Σ_j e_qj(i)²) over an (N, n) joint error array (m)."""
    e = np.asarray(e_q, dtype=float)
    return float(np.sqrt(np.sum(e * e) / e.shape[0]))


def rmse_translation(e_pose: np.ndarray) -> float:
    """RMSE_t over the x, y, z columns of an (N, 6) pose error array (m)."""
    e = np.asarray(e_pose, dtype=float)[:, :3]
    return float(np.sqrt(np.sum(e * e) / e.shape[0]))


def rmse_rotation(e_pose: np.ndarray) -> float:
    """RMSE_r over the φ, θ, ψ columns of an (N, 6) pose error array (rad)."""
    e = np.asarray(e_pose, dtype=float)[:, 3:6]
    return float(np.sqrt(np.sum(e * e) / e.shape[0]))


def rmse_per_axis(e_q: np.ndarray) -> np.ndarray:
    """Root mean square of each column (m)."""
    e = np.asarray(e_q, dtype=float)
    return np.sqrt(np.mean(e * e, axis=0))


def improvement(rmse_a: float, rmse_b: float) -> float:
    """Improvement of A over B in %: (RMSE_B − RMSE_A) / RMSE_B · 100."""
    if rmse_b == 0.0:
        raise ValueError("improvement over a baseline with zero RMSE is undefined")
    return (rmse_b - rmse_a) / rmse_b * 100.0


def energy(torque: np.ndarray, qdot: np.ndarray, k_alpha: np.ndarray | float, dt: float) -> float:
    """Motor energy ∫ Γᵀ θ̇_motor dt (J), with θ̇_motor = k_α q̇, by the rectangle rule."""
    tq = np.asarray(torque, dtype=float)
    w = np.asarray(qdot, dtype=float) * np.asarray(k_alpha, dtype=float)
    return float(np.sum(tq * w) * dt)


@dataclass(frozen=True)
class TrackingMetrics:
    """The per-run figures reported by ``hil run``, ``hil study`` and ``hil analyze``."""

    rmse_q: float
    rmse_axis: tuple[float, ...]
    max_abs_axis: tuple[float, ...]
    rmse_t: float | None
    rmse_r: float | None
    peak_torque: float
    energy: float
    samples: int


def tracking_metrics(
    q_d: np.ndarray,
    q: np.ndarray,
    torque: np.ndarray,
    qdot: np.ndarray,
    k_alpha: np.ndarray | float,
    dt: float,
    pose_error: np.ndarray | None = None,
) -> TrackingMetrics:
    """All tracking figures of one run from its sampled signals (SI units)."""
    e = np.asarray(q_d, dtype=float) - np.asarray(q, dtype=float)
    return TrackingMetrics(
        rmse_q=rmse_joint(e),
        rmse_axis=tuple(float(v) for v in rmse_per_axis(e)),
        max_abs_axis=tuple(float(v) for v in np.max(np.abs(e), axis=0)),
        rmse_t=None if pose_error is None else rmse_translation(pose_error),
        rmse_r=None if pose_error is None else rmse_rotation(pose_error),
        peak_torque=float(np.max(np.abs(torque))) if np.size(torque) else 0.0,
        energy=energy(torque, qdot, k_alpha, dt),
        samples=int(e.shape[0]),
    )
