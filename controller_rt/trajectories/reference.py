"""Sample a Cartesian path into the joint-space :class:`ReferenceTable` of a hexapod.

For every servo instant t_k = k·T: X_d = home + path(t_k) (absolute pose),
q_d = IK(X_d), twist ẋ_d = [Ṗ; E(η)η̇], q̇_d = J ẋ_d, and
q̈_d = J ẍ_d + J̇ ẋ_d with ẍ_d = [P̈; E η̈ + Ė η̇] (exact, no numerical differentiation).
Not real time: run it before the loop. Vectorised over samples (the model's per-sample
methods give the same numbers, checked in the tests).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from controller_rt.controllers.base import ReferenceTable
from controller_rt.controllers.common import (
    batch_jdot_xdot,
    batch_kinematics,
    euler_rate_matrices,
)
from controller_rt.trajectories.hexapod_paths import CartesianPath, make_path, repeated

log = logging.getLogger(__name__)


def build_reference(
    path: CartesianPath | str,
    model: Any,
    period: float,
    duration: float | None = None,
    repeats: int = 1,
) -> ReferenceTable:
    """Sample ``path`` at ``period`` into a joint reference for ``model``.

    Args:
        path: a :class:`CartesianPath` or a path name (``hexapod_paths.PATHS``).
        model: ``hil.core.robots.hexapod.dynamics.HexapodModel`` (only kinematics are used).
        period: servo period T (s), e.g. 0.0005 at 2 kHz.
        duration: sample only the first ``duration`` s (tests, demos); default the
            whole path. The path itself is not compressed: a shortened reference is the
            beginning of the full one.
        repeats: passes of the path, back to back (:class:`~controller_rt.trajectories.
            hexapod_paths.RepeatedPath`); ``duration`` may then reach their sum.

    Returns:
        ReferenceTable with N = floor(duration/T) + 1 samples from t = 0 and the
        absolute pose in ``pose``.
    """
    p = repeated(make_path(path) if isinstance(path, str) else path, repeats)
    if period <= 0.0:
        raise ValueError(f"period must be positive, got {period}")
    d = p.duration if duration is None else float(duration)
    if not 0.0 < d <= p.duration + 1e-12:
        raise ValueError(f"duration must be in (0, {p.duration}] s for {p.name}, got {d}")
    n = int(np.floor(d / period + 1e-9)) + 1
    t = np.arange(n) * period
    Xr, Xdr, Xddr = p.evaluate(t)
    pose = Xr + np.asarray(model.home_pose(), dtype=float)
    q = np.empty((n, 6))
    qd = np.empty((n, 6))
    qdd = np.empty((n, 6))
    chunk = 20000  # bounds the (chunk, 6, 6) temporaries
    for a in range(0, n, chunk):
        sl = slice(a, a + chunk)
        X = pose[sl]
        E, Ed = euler_rate_matrices(X[:, 3:], Xdr[sl, 3:])
        tw = np.empty_like(X)
        tw[:, :3] = Xdr[sl, :3]
        tw[:, 3:] = np.einsum("nij,nj->ni", E, Xdr[sl, 3:])
        twd = np.empty_like(X)
        twd[:, :3] = Xddr[sl, :3]
        twd[:, 3:] = np.einsum("nij,nj->ni", E, Xddr[sl, 3:]) + np.einsum(
            "nij,nj->ni", Ed, Xdr[sl, 3:]
        )
        kin = batch_kinematics(model, X)
        q[sl] = kin["q"]
        qd[sl] = np.einsum("nij,nj->ni", kin["J"], tw)
        qdd[sl] = np.einsum("nij,nj->ni", kin["J"], twd) + batch_jdot_xdot(kin, tw)
    log.debug("built reference %s: %d samples over %.3f s", p.name, n, t[-1])
    return ReferenceTable(t=t, q=q, qdot=qd, qddot=qdd, pose=pose)


def joint_maxima(ref: ReferenceTable) -> tuple[float, float]:
    """(max |q̇_d|, max |q̈_d|) over all legs and samples (m/s, m/s²)."""
    return float(np.max(np.abs(ref.qdot))), float(np.max(np.abs(ref.qddot)))
