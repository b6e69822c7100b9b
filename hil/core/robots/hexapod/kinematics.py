"""Hexapod kinematics: IK, the Jacobian, J̇ẋ, FK with its singularity guard
(docs/design.md §2.1), and the per-leg kinematics written once for both the nominal
model and the true plant (``drive_emulator.plants.hexapod``).

Conventions: pose ``X = [x, y, z, φ, θ, ψ]`` with ``R = Rz(ψ)·Ry(θ)·Rx(φ)``; twist
``ẋ = [v; ω]`` in the base frame; joint coordinates are leg lengths (m), ``q̇ = J·ẋ`` with
row i of J equal to ``[S_iᵀ, ((R·B_i) × S_i)ᵀ]``. The joints lie in z = 0 of their frames.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.linalg import lapack

from hil.core.robots.hexapod.params import HexapodParams
from hil.core.robots.hexapod.spatial import cross_rows, rotation

logger = logging.getLogger(__name__)

# Direct LAPACK calls: np.linalg's per-call overhead is several µs at 6x6 (measured here).
_dgetrf = lapack.dgetrf
_dgetrs = lapack.dgetrs
_dgecon = lapack.dgecon


class SingularPoseError(RuntimeError):
    """The Jacobian is (near) singular at the pose, or forward kinematics diverged."""


LegState = tuple[
    float, float, float, float, float, float, float, float, float, float, float, float, float, float
]


def leg_state(
    r00: float,
    r01: float,
    r10: float,
    r11: float,
    r20: float,
    r21: float,
    px: float,
    py: float,
    pz: float,
    ax: float,
    ay: float,
    bx0: float,
    by0: float,
) -> LegState:
    """One leg's geometry at pose (P, R): the per-leg kinematics of model and true plant.

    Args:
        r00 … r21: the first two columns of R (row-major r_ij); the joints lie in z = 0 of
            their frames (B_z = A_z = 0), so the third column never enters.
        px, py, pz: P, the platform origin in the base frame (m).
        ax, ay: base joint A_i; bx0, by0: platform joint B_i in platform axes (m).

    Returns:
        (b_x, b_y, b_z, l_x, l_y, l_z, q, 1/q, S_x, S_y, S_z, c_x, c_y, c_z) in plain
        floats: b = R·B_i, the leg vector l = P + b − A_i, its length q = ‖l‖, the unit
        leg vector S = l/q and c = b × S, so that the Jacobian row is [S, c]
        (docs/design.md §2.1).

    A plain function of floats (no numpy, no objects): numpy call overhead would dominate
    at this size, and a compiled substep loop can inline it.
    """
    bx = r00 * bx0 + r01 * by0
    by = r10 * bx0 + r11 * by0
    bz = r20 * bx0 + r21 * by0
    lx, ly, lz = px + bx - ax, py + by - ay, pz + bz
    q = math.sqrt(lx * lx + ly * ly + lz * lz)
    iq = 1.0 / q
    sx, sy, sz = lx * iq, ly * iq, lz * iq
    cx, cy, cz = by * sz - bz * sy, bz * sx - bx * sz, bx * sy - by * sx
    return bx, by, bz, lx, ly, lz, q, iq, sx, sy, sz, cx, cy, cz


def leg_rates(
    bx: float,
    by: float,
    bz: float,
    iq: float,
    sx: float,
    sy: float,
    sz: float,
    vx: float,
    vy: float,
    vz: float,
    wx: float,
    wy: float,
    wz: float,
) -> tuple[float, float]:
    """(q̇, J̇ẋ) of one leg from its :func:`leg_state` and the base-frame twist [v; ω].

    q̇ = S·u with u = v + ω × b the velocity of the platform joint, and
    J̇ẋ = (‖u‖² − q̇²)/q + S·(ω × (ω × b)) (docs/design.md §2.1); plain floats.
    """
    wbx, wby, wbz = wy * bz - wz * by, wz * bx - wx * bz, wx * by - wy * bx
    ux, uy, uz = vx + wbx, vy + wby, vz + wbz
    qd = sx * ux + sy * uy + sz * uz
    jd = (ux * ux + uy * uy + uz * uz - qd * qd) * iq + (
        sx * (wy * wbz - wz * wby) + sy * (wz * wbx - wx * wbz) + sz * (wx * wby - wy * wbx)
    )
    return qd, jd


def leg_swing(
    bx: float, by: float, bz: float, q: float, qd: float,
    vx: float, vy: float, vz: float, wx: float, wy: float, wz: float,
    li: float, jc: float, jv: float, ijr: float, h: float, acc: Any,
) -> tuple[float, float, float]:  # fmt: skip
    """One leg's swing inertia and passive-joint friction in the true plant's step
    (docs/design.md §2.1; also compiled in its kernel).

    The leg's swing rate ω_l = S × u_B / q (u_B = v + ω × b the platform joint's
    velocity) gives the generalised inertia and damping (I_l + h c_j) W W with
    WᵀW = (GᵀG − j jᵀ) / q², G = [I, −[b]×], j the leg's J row, and the explicit force
    −h c_j WᵀW ẋ; c_j is the chord of the joint friction at the substep's start (as
    the legs' c). The GᵀG parts are summed into ``acc`` (16 floats: Σκ, Σκ b, Σκ(|b|²I −
    bbᵀ) as xx yy zz xy xz yz, −Σ f Gᵀu_B), which :func:`swing_matrix` adds to the step
    matrix once per substep; the j jᵀ parts go with the leg's own row of the step:
    returns (c_j, κ, f q̇) with κ = (I_l + h c_j)/q² to subtract from the leg's weight
    and f q̇ = h c_j q̇/q² to add to its explicit term.
    """
    ux = vx + wy * bz - wz * by
    uy = vy + wz * bx - wx * bz
    uz = vz + wx * by - wy * bx
    iq2 = 1.0 / (q * q)
    w2 = (ux * ux + uy * uy + uz * uz - qd * qd) * iq2
    if w2 < 0.0:
        w2 = 0.0
    y = math.sqrt(w2) * ijr
    if y > 20.0:  # tanh(y) rounds to 1.0 beyond 19.1: skip the call in the sliding regime
        cj = jv + jc * ijr / y
    else:
        cj = jv + (jc * ijr * math.tanh(y) / y if y > 1e-8 else jc * ijr)
    kap = (li + h * cj) * iq2
    f = h * cj * iq2
    acc[0] += kap
    acc[1] += kap * bx
    acc[2] += kap * by
    acc[3] += kap * bz
    acc[4] += kap * (by * by + bz * bz)
    acc[5] += kap * (bx * bx + bz * bz)
    acc[6] += kap * (bx * bx + by * by)
    acc[7] -= kap * bx * by
    acc[8] -= kap * bx * bz
    acc[9] -= kap * by * bz
    acc[10] -= f * ux
    acc[11] -= f * uy
    acc[12] -= f * uz
    acc[13] -= f * (by * uz - bz * uy)
    acc[14] -= f * (bz * ux - bx * uz)
    acc[15] -= f * (bx * uy - by * ux)
    return cj, kap, f * qd


def swing_matrix(acc: Any, A: Any, rhs: Any) -> None:
    """Add Σκ GᵀG = Σκ [[I, −[b]×], [[b]×, |b|²I − bbᵀ]] and −Σ f Gᵀu_B (the sums
    :func:`leg_swing` collected in ``acc``) to the step matrix ``A`` and ``rhs``."""
    kk = acc[0]
    sx = acc[1]
    sy = acc[2]
    sz = acc[3]
    A[0, 0] += kk
    A[1, 1] += kk
    A[2, 2] += kk
    A[0, 4] += sz
    A[4, 0] += sz
    A[0, 5] -= sy
    A[5, 0] -= sy
    A[1, 3] -= sz
    A[3, 1] -= sz
    A[1, 5] += sx
    A[5, 1] += sx
    A[2, 3] += sy
    A[3, 2] += sy
    A[2, 4] -= sx
    A[4, 2] -= sx
    A[3, 3] += acc[4]
    A[4, 4] += acc[5]
    A[5, 5] += acc[6]
    A[3, 4] += acc[7]
    A[4, 3] += acc[7]
    A[3, 5] += acc[8]
    A[5, 3] += acc[8]
    A[4, 5] += acc[9]
    A[5, 4] += acc[9]
    for a in range(6):
        rhs[a] += acc[10 + a]


def leg_swing_rate2(
    bx: float, by: float, bz: float, q: float, qd: float,
    vx: float, vy: float, vz: float, wx: float, wy: float, wz: float,
) -> float:  # fmt: skip
    """ω_l² = (|u_B|² − q̇²) / q², a leg's squared swing rate (u_B = v + ω × b)."""
    ux = vx + wy * bz - wz * by
    uy = vy + wz * bx - wx * bz
    uz = vz + wx * by - wy * bx
    return (ux * ux + uy * uy + uz * uz - qd * qd) / (q * q)


class HexapodKinematics:
    """Kinematics of one hexapod geometry (no masses).

    Args:
        params: the preset (see :func:`hil.core.robots.hexapod.params.load_hexapod_preset`).
        platform_joint_order: leg i joins A_i to platform joint ``order[i]`` of the
            preset ring (default identity); for studying other leg pairings.

    All methods are pure (no state changes) and allocate only their small results.
    """

    def __init__(
        self, params: HexapodParams, platform_joint_order: Sequence[int] | None = None
    ) -> None:
        self.params = params
        self.A = params.base_joints
        self.B = params.platform_joints
        if platform_joint_order is not None:
            order = list(platform_joint_order)
            if sorted(order) != list(range(6)):
                raise ValueError(f"platform_joint_order={order}: must be a permutation of 0..5")
            self.B = self.B[order]
        self._A_l = self.A.tolist()
        self._B_l = self.B.tolist()
        self.cond_limit = params.cond_limit
        # the compiled FK's preallocated inputs and scratch (see _fk_kernel_py)
        self.compiled_fk = True  # use the kernel where numba is importable
        self._A6 = np.ascontiguousarray(self.A, dtype=float)
        self._B6 = np.ascontiguousarray(self.B, dtype=float)
        self._fk_q = np.zeros(6)
        self._fk_work = (np.zeros((6, 14)), np.zeros(6, dtype=np.int64))
        # the compiled rates kernel's outputs and scratch (see _rates_kernel_py)
        self._rates_out = (np.zeros((3, 3)), np.zeros((6, 6)), np.zeros(6), np.zeros(6))
        self._rates_work = (np.zeros((6, 14)), np.zeros(6, dtype=np.int64))
        # ... and Pinocchio's inputs at that pose and twist: qpin (7), ν (6), Ṫᵀẋ (6)
        self._rates_pin = (np.zeros(7), np.zeros(6), np.zeros(6))

    # -- kinematics ----------------------------------------------------------------------
    def home_pose(self) -> np.ndarray:
        """[0, 0, h, 0, 0, 0]."""
        return np.array([0.0, 0.0, self.params.home_height, 0.0, 0.0, 0.0])

    def _legs(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R, b = R·B_i (6,3), S (6,3), q (6,))."""
        R = rotation(X[3], X[4], X[5])
        b = self.B @ R.T
        L = b + (X[:3] - self.A)
        q = np.sqrt((L * L).sum(axis=1))
        return R, b, L / q[:, None], q

    def _kin(
        self, X: np.ndarray, twist: np.ndarray | None, Rm: np.ndarray | None = None
    ) -> tuple[list[float], list[list[float]], list[float]]:
        """(q, J rows, J̇ẋ) in plain floats, one pass over the legs.

        Numpy call overhead dominates at this size, so the per-leg arithmetic is scalar.
        ``twist=None`` skips J̇ẋ (returned empty).
        """
        R = (rotation(X[3], X[4], X[5]) if Rm is None else Rm).tolist()
        (r00, r01, _), (r10, r11, _), (r20, r21, _) = R
        px, py, pz = float(X[0]), float(X[1]), float(X[2])
        if twist is not None:
            vx, vy, vz, wx, wy, wz = (float(v) for v in twist)
        qs: list[float] = []
        rows: list[list[float]] = []
        jds: list[float] = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A_l, self._B_l, strict=True):
            bx, by, bz, _, _, _, q, iq, sx, sy, sz, cx, cy, cz = leg_state(
                r00, r01, r10, r11, r20, r21, px, py, pz, ax, ay, bx0, by0
            )
            qs.append(q)
            rows.append([sx, sy, sz, cx, cy, cz])
            if twist is not None:
                # The sum is grouped left to right here, unlike leg_rates' J̇ẋ: the two
                # differ in the last bit, and the nominal model's results are kept as
                # they were (see leg_rates for the true plant's form).
                wbx, wby, wbz = wy * bz - wz * by, wz * bx - wx * bz, wx * by - wy * bx
                ux, uy, uz = vx + wbx, vy + wby, vz + wbz
                qd = sx * ux + sy * uy + sz * uz
                jds.append(
                    (ux * ux + uy * uy + uz * uz - qd * qd) * iq
                    + sx * (wy * wbz - wz * wby)
                    + sy * (wz * wbx - wx * wbz)
                    + sz * (wx * wby - wy * wbx)
                )
        return qs, rows, jds

    def ik(self, X: np.ndarray) -> np.ndarray:
        """Leg lengths q_i = ‖P + R·B_i − A_i‖ (m), (6,)."""
        R = rotation(X[3], X[4], X[5])
        L = self.B @ R.T + (X[:3] - self.A)
        return np.sqrt((L * L).sum(axis=1))

    def leg_vectors(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S (6,3) unit leg vectors from A_i to B_i, q (6,))."""
        _, _, S, q = self._legs(X)
        return S, q

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """J (6,6) with q̇ = J·[v; ω]; row i = [S_iᵀ, ((R B_i) × S_i)ᵀ]."""
        return np.array(self._kin(X, None)[1])

    def _jacobian_parts(
        self, X: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R, b, S, q, J) at pose X."""
        R, b, S, q = self._legs(X)
        J = np.empty((6, 6))
        J[:, :3] = S
        J[:, 3:] = cross_rows(b, S)
        return R, b, S, q, J

    def twist_from_joint_rates(self, X: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """ẋ = J⁻¹ q̇ at pose X (e.g. after :meth:`fk` of a measured sample)."""
        lu, piv, info = _dgetrf(np.array(self._kin(X, None)[1]))
        if info != 0:
            raise SingularPoseError(f"twist_from_joint_rates: J is singular at pose {X}")
        return _dgetrs(lu, piv, np.asarray(qdot, dtype=float))[0]

    def rates_terms(
        self, X: np.ndarray, qdot: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """(R, J⁻¹, ẋ, J̇ẋ) at pose X for joint rates q̇ (J ẋ = q̇) in one compiled pass:
        one rotation, one pass over the legs, one LU for both J⁻¹ and ẋ. None without
        numba or when J's LU meets a zero pivot (the caller takes the LAPACK path, which
        raises). The arrays are this instance's scratch, overwritten by the next call, as
        is ``self._rates_pin`` (rnea's inputs at X and ẋ, see :func:`_rates_kernel_py`).

        Agrees with ``rotation``, ``twist_from_joint_rates`` and ``_kin``'s J̇ẋ to the
        last bits (the same operations, J⁻¹ by LU solves instead of LAPACK's dgetri)."""
        kernel = _rates_kernel()
        if kernel is None:
            return None
        R, Ji, tw, jd = self._rates_out
        qa = self._fk_q
        qa[:] = qdot
        X = np.asarray(X, dtype=float)
        if kernel(X, qa, self._A6, self._B6, *self._rates_work, R, Ji, tw, jd, *self._rates_pin):
            return None
        return R, Ji, tw, jd

    def jacobian_dot(self, X: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """J̇ (6,6) along the twist: row i = [Ṡ_iᵀ, ((ω×b_i)×S_i + b_i×Ṡ_i)ᵀ]."""
        _, b, S, q, J = self._jacobian_parts(X)
        w = twist[3:]
        qd = J @ twist
        wb = cross_rows(np.broadcast_to(w, b.shape), b)  # ω × b_i
        u = twist[:3] + wb  # velocity of platform joint i
        Sd = (u - qd[:, None] * S) / q[:, None]
        Jd = np.empty((6, 6))
        Jd[:, :3] = Sd
        Jd[:, 3:] = cross_rows(wb, S) + cross_rows(b, Sd)
        return Jd

    def jdot_xdot(self, X: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """J̇·ẋ (6,) without forming J̇: (‖u_i‖² − q̇_i²)/q_i + S_i·(ω×(ω×b_i))."""
        _, b, S, q, J = self._jacobian_parts(X)
        return self._jdot_xdot(b, S, q, J, twist)

    @staticmethod
    def _jdot_xdot(
        b: np.ndarray, S: np.ndarray, q: np.ndarray, J: np.ndarray, twist: np.ndarray
    ) -> np.ndarray:
        w = twist[3:]
        wb = cross_rows(np.broadcast_to(w, b.shape), b)
        u = twist[:3] + wb
        qd = J @ twist
        wwb = cross_rows(np.broadcast_to(w, b.shape), wb)
        return ((u * u).sum(axis=1) - qd * qd) / q + (S * wwb).sum(axis=1)

    @staticmethod
    def euler_rate_matrix(X: np.ndarray) -> np.ndarray:
        """E(η) (3,3) with ω = E·[φ̇, θ̇, ψ̇] for R = Rz(ψ)Ry(θ)Rx(φ)."""
        ct, st = math.cos(X[4]), math.sin(X[4])
        cp, sp = math.cos(X[5]), math.sin(X[5])
        return np.array(((cp * ct, -sp, 0.0), (sp * ct, cp, 0.0), (-st, 0.0, 1.0)))

    @staticmethod
    def euler_rate_matrix_dot(X: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
        """Ė (3,3): time derivative of E(η) along η̇."""
        ct, st = math.cos(X[4]), math.sin(X[4])
        cp, sp = math.cos(X[5]), math.sin(X[5])
        td, pd = eta_dot[1], eta_dot[2]
        return np.array(
            (
                (-sp * pd * ct - cp * st * td, -cp * pd, 0.0),
                (cp * pd * ct - sp * st * td, -sp * pd, 0.0),
                (-ct * td, 0.0, 0.0),
            )
        )

    def pose_rates_to_twist(self, X: np.ndarray, Xdot: np.ndarray) -> np.ndarray:
        """[Ṗ; E(η) η̇]."""
        out = np.empty(6)
        out[:3] = Xdot[:3]
        out[3:] = self.euler_rate_matrix(X) @ Xdot[3:]
        return out

    def pose_acc_to_twist_dot(
        self, X: np.ndarray, Xdot: np.ndarray, Xddot: np.ndarray
    ) -> np.ndarray:
        """[P̈; E η̈ + Ė η̇]."""
        out = np.empty(6)
        out[:3] = Xddot[:3]
        out[3:] = (
            self.euler_rate_matrix(X) @ Xddot[3:]
            + self.euler_rate_matrix_dot(X, Xdot[3:]) @ Xdot[3:]
        )
        return out

    def fk_series(self, q: np.ndarray, X0: np.ndarray) -> np.ndarray:
        """Forward kinematics of a joint series (N, 6), each sample warm-started from the
        previous pose as on the hardware; ``X0`` seeds the first (e.g. the desired pose)."""
        out = np.empty((q.shape[0], 6))
        X = np.asarray(X0, dtype=float).copy()
        for k in range(q.shape[0]):
            X = self.fk(q[k], X)
            out[k] = X
        return out

    def fk(
        self,
        q: np.ndarray,
        X0: np.ndarray,
        iterations: int = 12,
        tol: float = 1e-11,
    ) -> np.ndarray:
        """Forward kinematics by Newton–Raphson on q(X) − q, warm-started from ``X0``.

        Each iteration solves (J·blkdiag(I, E)) ΔX = q − q(X), reusing the first
        iterate's LU factorisation while the residual falls by more than 1000× per step
        (simplified Newton) and refactoring otherwise. Stops when max|q(X) − q| < ``tol``
        (m); from the previous servo sample that takes 2 iterations.

        With numba importable this runs as one compiled kernel on preallocated scratch
        (``_fk_kernel_py``: the same steps, agreeing with :meth:`_fk_python` to well
        below 1e-12 m, a few µs instead of ~60); any iterate it cannot finish on (no
        convergence, the singularity guard) is redone by the Python path, which raises.
        The scratch is per instance: one thread at a time per kinematics object.

        Raises:
            SingularPoseError: cond(J) exceeds ``params.cond_limit`` at an iterate, or
                no convergence within ``iterations``.
        """
        kernel = _fk_kernel() if self.compiled_fk else None
        if kernel is not None:
            X = np.array(X0, dtype=float)
            qa = self._fk_q
            qa[:] = q
            if (
                kernel(qa, X, self._A6, self._B6, iterations, tol, self.cond_limit, *self._fk_work)
                == FK_OK
            ):
                return X
            # not converged or near-singular: the Python path decides (and names the error)
        return self._fk_python(q, X0, iterations, tol)

    def _fk_python(self, q: np.ndarray, X0: np.ndarray, iterations: int, tol: float) -> np.ndarray:
        """:meth:`fk` in Python with LAPACK (the reference the compiled kernel matches)."""
        X = np.array(X0, dtype=float)
        qm = [float(v) for v in q]
        err = prev_err = math.inf
        lu = piv = None
        for it in range(iterations + 1):
            if lu is None:
                qx, rows, _ = self._kin(X, None)
            else:
                qx = self._ik_list(X)
            r = [a - b for a, b in zip(qm, qx, strict=True)]
            err = max(abs(v) for v in r)
            if err < tol:
                return X
            if it == iterations:
                break
            if lu is not None and err > 1e-3 * prev_err:
                # far from the solution (cold start): refresh the Jacobian, full Newton
                qx, rows, _ = self._kin(X, None)
                lu = None
            if lu is None:
                lu, piv = self._fk_factor(X, rows)
            prev_err = err
            # Simplified Newton: the first iterate's factorisation is reused; from a warm
            # start the steps are so small that convergence stays practically quadratic.
            dx, _ = _dgetrs(lu, piv, np.array(r))
            X += dx
        raise SingularPoseError(
            f"fk: no convergence in {iterations} iterations (residual {err:.3g} m > "
            f"tol {tol:g} m) from X0 = {np.array2string(np.asarray(X0), precision=5)}"
        )

    def _fk_factor(self, X: np.ndarray, rows: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
        """LU of ∂q/∂X = J·blkdiag(I, E(η)), with the singularity guard."""
        E = self.euler_rate_matrix(X).tolist()
        jx = [
            [
                *row[:3],
                row[3] * E[0][0] + row[4] * E[1][0] + row[5] * E[2][0],
                row[3] * E[0][1] + row[4] * E[1][1] + row[5] * E[2][1],
                row[5] + row[3] * E[0][2] + row[4] * E[1][2],
            ]
            for row in rows
        ]
        lu, piv, info = _dgetrf(np.array(jx))
        anorm = max(sum(abs(row[j]) for row in jx) for j in range(6))
        rcond = _dgecon(lu, anorm, norm="1")[0] if info == 0 else 0.0
        # The guard uses LAPACK's 1-norm estimate of cond(J·blkdiag(I, E)): an SVD would
        # cost more than the whole Newton step; at the workspace's small angles E ≈ I and
        # cond₁ is within a factor 6 of the 2-norm cond(J).
        if rcond * self.cond_limit < 1.0:
            c = math.inf if rcond == 0.0 else 1.0 / rcond
            raise SingularPoseError(
                f"fk: cond(J) ≈ {c:.3g} exceeds the limit {self.cond_limit:g} "
                f"at pose {np.array2string(X, precision=5)}"
            )
        return lu, piv

    def _ik_list(self, X: np.ndarray) -> list[float]:
        """Leg lengths as plain floats (the FK residual)."""
        R = rotation(X[3], X[4], X[5]).tolist()
        (r00, r01, _), (r10, r11, _), (r20, r21, _) = R
        px, py, pz = float(X[0]), float(X[1]), float(X[2])
        out = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A_l, self._B_l, strict=True):
            lx = px + r00 * bx0 + r01 * by0 - ax
            ly = py + r10 * bx0 + r11 * by0 - ay
            lz = pz + r20 * bx0 + r21 * by0
            out.append(math.sqrt(lx * lx + ly * ly + lz * lz))
        return out

    def condition_number(self, X: np.ndarray) -> float:
        """cond(J(X)) (2-norm)."""
        s = np.linalg.svd(self.jacobian(X), compute_uv=False)
        return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


# -- compiled forward kinematics ------------------------------------------------------------
# The servo-cycle FK (docs/design.md §2.1, §3) as one numba kernel over preallocated arrays:
# the same simplified Newton as HexapodKinematics.fk, step for step (the same iteration
# rule, residual order of operations and tolerance), with a 6×6 LU by partial pivoting in
# place of LAPACK's. Its singularity guard is the *exact* 1-norm condition number
# ‖A‖₁‖A⁻¹‖₁, which bounds LAPACK's estimate from above; whenever the kernel does not
# return a converged pose (no convergence, a zero pivot, the guard) the Python path runs
# from X0 again and decides, so errors and their messages are the Python path's. numba is
# optional: without it every call takes the Python path.

FK_OK, FK_NO_CONVERGENCE, FK_GUARD = 0, 1, 2


def _fk_kernel_py(
    q: np.ndarray,
    X: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    iterations: int,
    tol: float,
    cond_limit: float,
    work: np.ndarray,
    piv: np.ndarray,
) -> int:
    """Newton FK in place on ``X`` (6,) for leg lengths ``q``; returns an FK_* status.

    ``work`` is (6, 14) scratch: the LU of ∂q/∂X (cols 0-5), the Jacobian rows
    [S_i, b_i × S_i] (6-11), the residual (12) and a solve's right-hand side (13);
    ``piv`` (6,) int64 holds the LU's row swaps. Nothing is allocated.
    """
    lu = work[:, 0:6]
    inv = work[:, 6:12]
    r = work[:, 12]
    prev_err = np.inf
    have_lu = False
    for it in range(iterations + 1):
        cf, sf = math.cos(X[3]), math.sin(X[3])
        ct, st = math.cos(X[4]), math.sin(X[4])
        cp, sp = math.cos(X[5]), math.sin(X[5])
        r00, r01 = cp * ct, cp * st * sf - sp * cf
        r10, r11 = sp * ct, sp * st * sf + cp * cf
        r20, r21 = -st, ct * sf
        px, py, pz = X[0], X[1], X[2]
        need_rows = not have_lu
        err = 0.0
        for i in range(6):
            ax, ay, bx0, by0 = A[i, 0], A[i, 1], B[i, 0], B[i, 1]
            if need_rows:  # the Jacobian row [S, c] into inv (cols 6-11 of work)
                ls = _leg_state(r00, r01, r10, r11, r20, r21, px, py, pz, ax, ay, bx0, by0)
                qi = ls[6]
                inv[i, 0], inv[i, 1], inv[i, 2] = ls[8], ls[9], ls[10]
                inv[i, 3], inv[i, 4], inv[i, 5] = ls[11], ls[12], ls[13]
            else:  # HexapodKinematics._ik_list's order of operations
                lx = px + r00 * bx0 + r01 * by0 - ax
                ly = py + r10 * bx0 + r11 * by0 - ay
                lz = pz + r20 * bx0 + r21 * by0
                qi = math.sqrt(lx * lx + ly * ly + lz * lz)
            d = q[i] - qi
            r[i] = d
            if abs(d) > err:
                err = abs(d)
        if err < tol:
            return FK_OK
        if it == iterations:
            break
        if have_lu and err > 1e-3 * prev_err:
            have_lu = False  # far from the solution: refresh the Jacobian, full Newton
            for i in range(6):
                ls = _leg_state(
                    r00, r01, r10, r11, r20, r21, px, py, pz, A[i, 0], A[i, 1], B[i, 0], B[i, 1]
                )
                inv[i, 0], inv[i, 1], inv[i, 2] = ls[8], ls[9], ls[10]
                inv[i, 3], inv[i, 4], inv[i, 5] = ls[11], ls[12], ls[13]
        if not have_lu:
            # ∂q/∂X = J·blkdiag(I, E(η)) (HexapodKinematics._fk_factor), rows in `inv`
            e00, e01 = cp * ct, -sp
            e10, e11 = sp * ct, cp
            e20 = -st
            anorm = 0.0
            for i in range(6):
                j3, j4, j5 = inv[i, 3], inv[i, 4], inv[i, 5]
                lu[i, 0], lu[i, 1], lu[i, 2] = inv[i, 0], inv[i, 1], inv[i, 2]
                lu[i, 3] = j3 * e00 + j4 * e10 + j5 * e20
                lu[i, 4] = j3 * e01 + j4 * e11 + j5 * 0.0
                lu[i, 5] = j5 + j3 * 0.0 + j4 * 0.0
            for j in range(6):
                s = 0.0
                for i in range(6):
                    s += abs(lu[i, j])
                if s > anorm:
                    anorm = s
            if not _lu_factor(lu, piv):
                return FK_GUARD
            # the guard: exact ‖A⁻¹‖₁ from the LU, column by column
            ainv = 0.0
            for col in range(6):
                w = work[:, 13]
                for i in range(6):
                    w[i] = 0.0
                w[col] = 1.0
                _lu_solve(lu, piv, w)
                s = 0.0
                for i in range(6):
                    s += abs(w[i])
                if s > ainv:
                    ainv = s
            if anorm * ainv > cond_limit:
                return FK_GUARD
            have_lu = True
        prev_err = err
        w = work[:, 13]
        for i in range(6):
            w[i] = r[i]
        _lu_solve(lu, piv, w)
        for i in range(6):
            X[i] += w[i]
    return FK_NO_CONVERGENCE


def _lu_factor_py(lu: np.ndarray, piv: np.ndarray) -> bool:
    """LU of the 6×6 ``lu`` in place, partial pivoting, row swaps into ``piv``; False on a
    zero pivot. The factorisation :func:`_lu_solve_py` solves with."""
    for c in range(6):
        p = c
        big = abs(lu[c, c])
        for i in range(c + 1, 6):
            if abs(lu[i, c]) > big:
                big = abs(lu[i, c])
                p = i
        piv[c] = p
        if big == 0.0:
            return False
        if p != c:
            for j in range(6):
                t = lu[c, j]
                lu[c, j] = lu[p, j]
                lu[p, j] = t
        d = 1.0 / lu[c, c]
        for i in range(c + 1, 6):
            lu[i, c] *= d
            f = lu[i, c]
            for j in range(c + 1, 6):
                lu[i, j] -= f * lu[c, j]
    return True


def _lu_solve_py(lu: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:
    """Solve in place with the LU of :func:`_fk_kernel_py` (row swaps ``piv``)."""
    for c in range(6):
        p = piv[c]
        if p != c:
            t = b[c]
            b[c] = b[p]
            b[p] = t
    for i in range(6):
        s = b[i]
        for j in range(i):
            s -= lu[i, j] * b[j]
        b[i] = s
    for i in range(5, -1, -1):
        s = b[i]
        for j in range(i + 1, 6):
            s -= lu[i, j] * b[j]
        b[i] = s / lu[i, i]


def _rates_kernel_py(
    X: np.ndarray,
    qdot: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    work: np.ndarray,
    piv: np.ndarray,
    R: np.ndarray,
    Ji: np.ndarray,
    twist: np.ndarray,
    jd: np.ndarray,
    qpin: np.ndarray,
    nu: np.ndarray,
    acc: np.ndarray,
) -> int:
    """R (3,3), J⁻¹ (6,6), ẋ = J⁻¹q̇ and J̇ẋ (6,) at pose X, in place; 0, or 1 on a zero
    pivot. ``work`` (6, 14): the LU (cols 0-5), per leg b, S and 1/q (6-12), a column
    (13); ``piv`` (6,) int64. Operations in the order of :func:`rotation`,
    :func:`leg_state` and ``HexapodKinematics._kin``. Nothing is allocated.

    Also Pinocchio's inputs for the platform's rnea at (X, ẋ) (``HexapodModel._pin_terms``):
    the free-flyer configuration ``qpin`` (7,) = [P; quaternion x, y, z, w of R, by
    Eigen's conversion from a rotation matrix], the body-frame twist ``nu`` = Tᵀẋ and the
    correction acceleration ``acc`` = [−Rᵀ(ω × v); 0]."""
    cf, sf = math.cos(X[3]), math.sin(X[3])
    ct, st = math.cos(X[4]), math.sin(X[4])
    cp, sp = math.cos(X[5]), math.sin(X[5])
    R[0, 0], R[0, 1], R[0, 2] = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    R[1, 0], R[1, 1], R[1, 2] = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    R[2, 0], R[2, 1], R[2, 2] = -st, ct * sf, ct * cf
    r00, r01, r10, r11, r20, r21 = R[0, 0], R[0, 1], R[1, 0], R[1, 1], R[2, 0], R[2, 1]
    px, py, pz = X[0], X[1], X[2]
    lu = work[:, 0:6]
    for i in range(6):
        bx, by, bz, _, _, _, _, iq, sx, sy, sz, cx, cy, cz = _leg_state(
            r00, r01, r10, r11, r20, r21, px, py, pz, A[i, 0], A[i, 1], B[i, 0], B[i, 1]
        )
        lu[i, 0], lu[i, 1], lu[i, 2], lu[i, 3], lu[i, 4], lu[i, 5] = sx, sy, sz, cx, cy, cz
        work[i, 6], work[i, 7], work[i, 8] = bx, by, bz
        work[i, 9], work[i, 10], work[i, 11], work[i, 12] = sx, sy, sz, iq
    if not _lu_factor(lu, piv):
        return 1
    w = work[:, 13]
    for col in range(6):
        for i in range(6):
            w[i] = 0.0
        w[col] = 1.0
        _lu_solve(lu, piv, w)
        for i in range(6):
            Ji[i, col] = w[i]
    for i in range(6):
        w[i] = qdot[i]
    _lu_solve(lu, piv, w)
    for i in range(6):
        twist[i] = w[i]
    vx, vy, vz, wx, wy, wz = twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]
    for i in range(6):
        bx, by, bz = work[i, 6], work[i, 7], work[i, 8]
        sx, sy, sz, iq = work[i, 9], work[i, 10], work[i, 11], work[i, 12]
        wbx, wby, wbz = wy * bz - wz * by, wz * bx - wx * bz, wx * by - wy * bx
        ux, uy, uz = vx + wbx, vy + wby, vz + wbz
        qd = sx * ux + sy * uy + sz * uz
        jd[i] = (
            (ux * ux + uy * uy + uz * uz - qd * qd) * iq
            + sx * (wy * wbz - wz * wby)
            + sy * (wz * wbx - wx * wbz)
            + sz * (wx * wby - wy * wbx)
        )
    _pin_inputs(R, X, twist, qpin, nu, acc)
    return 0


def _pin_inputs(
    R: np.ndarray,
    X: np.ndarray,
    twist: np.ndarray,
    qpin: np.ndarray,
    nu: np.ndarray,
    acc: np.ndarray,
) -> None:
    """``_rates_kernel_py``'s Pinocchio inputs (its docstring), in the operation order of
    Eigen's ``Quaternion(Matrix3)`` and of ``HexapodModel._pin_terms``."""
    qpin[0], qpin[1], qpin[2] = X[0], X[1], X[2]
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        qpin[6] = 0.5 * t
        t = 0.5 / t
        qpin[3] = (R[2, 1] - R[1, 2]) * t
        qpin[4] = (R[0, 2] - R[2, 0]) * t
        qpin[5] = (R[1, 0] - R[0, 1]) * t
    else:
        i = 0
        if R[1, 1] > R[0, 0]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        j = (i + 1) % 3
        k = (j + 1) % 3
        t = math.sqrt(R[i, i] - R[j, j] - R[k, k] + 1.0)
        qpin[3 + i] = 0.5 * t
        t = 0.5 / t
        qpin[6] = (R[k, j] - R[j, k]) * t
        qpin[3 + j] = (R[j, i] + R[i, j]) * t
        qpin[3 + k] = (R[k, i] + R[i, k]) * t
    vx, vy, vz, wx, wy, wz = twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]
    cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx  # ω × v
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    nu[0] = r00 * vx + r10 * vy + r20 * vz
    nu[1] = r01 * vx + r11 * vy + r21 * vz
    nu[2] = r02 * vx + r12 * vy + r22 * vz
    nu[3] = r00 * wx + r10 * wy + r20 * wz
    nu[4] = r01 * wx + r11 * wy + r21 * wz
    nu[5] = r02 * wx + r12 * wy + r22 * wz
    acc[0] = -(r00 * cx + r10 * cy + r20 * cz)
    acc[1] = -(r01 * cx + r11 * cy + r21 * cz)
    acc[2] = -(r02 * cx + r12 * cy + r22 * cz)
    acc[3] = 0.0
    acc[4] = 0.0
    acc[5] = 0.0


def _joint_terms_py(
    Ji: np.ndarray,
    Mp: np.ndarray,
    Cp: np.ndarray,
    Gp: np.ndarray,
    jd: np.ndarray,
    k_f: float,
    rotor: float,
    g: float,
    gravity_from_mass: bool,
    K: np.ndarray,
    M: np.ndarray,
    Cqd: np.ndarray,
    G: np.ndarray,
) -> None:
    """The joint-space products of ``HexapodModel.joint_dynamics`` in place:
    K = k_f J⁻ᵀ M_p, M = K J⁻¹ + rotor I, C q̇ = k_f J⁻ᵀ C_p − K (J⁻¹ J̇ẋ), G = g K[:, 2]
    (or k_f J⁻ᵀ G_p). ``K`` (6,6) is scratch."""
    for i in range(6):
        for j in range(6):
            s = 0.0
            for m in range(6):
                s += Ji[m, i] * (k_f * Mp[m, j])
            K[i, j] = s
    for i in range(6):
        for j in range(6):
            s = 0.0
            for m in range(6):
                s += K[i, m] * Ji[m, j]
            M[i, j] = s
        M[i, i] += rotor
    a = np.empty(6)
    for m in range(6):
        s = 0.0
        for j in range(6):
            s += Ji[m, j] * jd[j]
        a[m] = s
    for i in range(6):
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        for m in range(6):
            s1 += Ji[m, i] * Cp[m]
            s2 += K[i, m] * a[m]
            s3 += Ji[m, i] * Gp[m]
        Cqd[i] = k_f * s1 - s2
        G[i] = g * K[i, 2] if gravity_from_mass else k_f * s3


def _joint_terms_pin_py(
    Ji: np.ndarray,
    R: np.ndarray,
    tau: np.ndarray,
    Mp: np.ndarray,
    jd: np.ndarray,
    k_f: float,
    rotor: float,
    g: float,
    gravity_from_mass: bool,
    K: np.ndarray,
    Cp: np.ndarray,
    Gp: np.ndarray,
    M: np.ndarray,
    Cqd: np.ndarray,
    G: np.ndarray,
) -> None:
    """:func:`_joint_terms_py` from Pinocchio's outputs as ``HexapodModel._pin_terms``
    turns them into platform terms: C_pẋ + G_p = T τ (T = blkdiag(R, R)), G_p = g M_p[:, 2],
    C_p = (C_pẋ + G_p) − G_p, the same operations in the same order. ``K``, ``Cp``, ``Gp``
    are scratch."""
    tx, ty, tz, nx, ny, nz = tau[0], tau[1], tau[2], tau[3], tau[4], tau[5]
    for i in range(3):
        Cp[i] = R[i, 0] * tx + R[i, 1] * ty + R[i, 2] * tz
        Cp[3 + i] = R[i, 0] * nx + R[i, 1] * ny + R[i, 2] * nz
    for i in range(6):
        Gp[i] = g * Mp[i, 2]
        Cp[i] = Cp[i] - Gp[i]
    _joint_terms(Ji, Mp, Cp, Gp, jd, k_f, rotor, g, gravity_from_mass, K, M, Cqd, G)


_lu_factor = _lu_factor_py
_lu_solve = _lu_solve_py
_leg_state = leg_state  # rebound to its compiled form with the kernels
_joint_terms = _joint_terms_py  # likewise
_KERNEL: list[Any] = []  # [the compiled kernel, or None without numba], once looked up
_RATES: list[Any] = []  # [the compiled rates kernel, or None], once looked up


def _rates_kernel() -> Any:
    """The compiled :func:`_rates_kernel_py`, or None without numba (loaded at first use)."""
    if not _RATES:
        if _fk_kernel() is None:  # imports numba and compiles _lu_factor, _lu_solve first
            _RATES.append(None)
        else:
            import numba

            global _pin_inputs, _joint_terms
            _pin_inputs = numba.njit(cache=True)(_pin_inputs)
            _joint_terms = numba.njit(cache=True)(_joint_terms_py)
            _RATES.append(numba.njit(cache=True)(_rates_kernel_py))
            _RATES.append(_joint_terms)
            _RATES.append(numba.njit(cache=True)(_joint_terms_pin_py))
    return _RATES[0]


def _joint_terms_kernel() -> Any:
    """The compiled :func:`_joint_terms_py`, or None without numba."""
    _rates_kernel()
    return _RATES[1] if _RATES[0] is not None else None


def _joint_terms_pin_kernel() -> Any:
    """The compiled :func:`_joint_terms_pin_py`, or None without numba."""
    _rates_kernel()
    return _RATES[2] if _RATES[0] is not None else None


def _fk_kernel() -> Any:
    """The compiled FK kernel, or None without numba. numba is imported (and the kernel
    loaded from its cache, or compiled) at the first call only: a process that never
    runs FK (the drive emulator, every law but SMC) does not pay for it."""
    global _lu_factor, _lu_solve, _leg_state
    if not _KERNEL:
        try:
            import numba
        except ImportError:
            logger.debug("numba not importable: forward kinematics runs in Python")
            _KERNEL.append(None)
        else:
            _lu_factor = numba.njit(cache=True)(_lu_factor_py)
            _lu_solve = numba.njit(cache=True)(_lu_solve_py)
            _leg_state = numba.njit(cache=True)(leg_state)
            _KERNEL.append(numba.njit(cache=True)(_fk_kernel_py))
    return _KERNEL[0]
