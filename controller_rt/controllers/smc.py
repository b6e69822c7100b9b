"""SMC (docs/design.md §3, computed-torque sliding mode, baseline of the MISTRAL experiments).

s = ė + λ e,  Γ = M(q)(q̈_d + λ ė + K tanh(s/φ)) + C(q, q̇) q̇ + G(q) + Γ_f(q̇).

The model terms are evaluated at the *measured* state, so every cycle needs the
measured pose: forward kinematics by Newton warm-started from the previous cycle's
pose, then the twist from J·twist = q̇. This is the expensive law (one FK and one
dynamics evaluation per cycle, both compiled around Pinocchio's platform terms; measured
cost in docs/design.md §3.1).

Friction term (ours, docs/design.md §3.1): with ``friction_state = "desired"`` (preset)
Γ_f is evaluated at q̇_d, as in the feedforward, instead of the measured q̇. The
measured-velocity compensation k_f f_s tanh(q̇/φ_f) has the slope k_f f_s/φ_f ≈ 353 N·m·s/m
inside its layer: a negative damping 17 × the law's own (M_ii (λ + K/φ)), which on its own
drove the errors to ~0.9 mm on a plant with every unmodelled effect off.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller_rt.controllers.base import ReferenceTable
from controller_rt.controllers.common import NominalModel, ReferenceController, smooth_sign


class SMC(ReferenceController):
    """Computed-torque sliding mode: λ (1/s), K (m/s²), φ (m/s)."""

    name = "smc"

    def __init__(
        self,
        nominal: NominalModel,
        period: float,
        lam: float,
        k: float,
        phi: float,
        friction_state: str = "measured",
    ) -> None:
        super().__init__(nominal, period)
        if phi <= 0.0:
            raise ValueError(f"boundary layer phi must be positive, got {phi}")
        if friction_state not in ("measured", "desired"):
            raise ValueError(
                f"friction_state {friction_state!r} is not allowed; allowed: measured, desired"
            )
        self.friction_state = friction_state
        self._fric_d = np.zeros((1, self.n))
        self.lam = float(lam)
        self.k = float(k)
        self.phi = float(phi)
        self._X0 = nominal.home()
        self.pose = self._X0.copy()
        self._acc = np.zeros(self.n)

    def _prepare(self, ref: ReferenceTable) -> None:
        if ref.pose is not None:
            self._X0 = np.asarray(ref.pose[0], dtype=float).copy()
        if self.friction_state == "desired":
            self._fric_d = self.nominal.friction(self._qdd)

    def reset(self) -> None:
        self.e[:] = 0.0
        self.edot[:] = 0.0
        self.s[:] = 0.0
        self.torque[:] = 0.0
        self.pose[:] = self._X0

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Computed torque at the measured pose (FK warm-started). Real-time safe."""
        law = _law_kernel()
        if law is not None and self.friction_state == "desired":
            nm = self.nominal
            i = k if k < self._last else self._last
            self.pose[:] = nm.forward_kinematics(q, self.pose)
            M, Cqd, G = nm.dynamics_from_rates(self.pose, qdot)
            law(
                self._qd[i], self._qdv[i], self._qddd[i], self._fric_d[i], q, qdot,
                self.lam, self.k, self.phi, M, Cqd, G,
                self.e, self.edot, self.s, self.torque,
            )  # fmt: skip
            return self.torque.copy()
        return self._update_numpy(k, q, qdot)

    def _update_numpy(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """:meth:`update` in numpy (without numba, or with the friction at q̇)."""
        i = self._errors(k, q, qdot)
        s, a, b = self.s, self._acc, self._buf
        np.multiply(self.e, self.lam, out=s)
        s += self.edot
        # desired acceleration of the computed-torque law
        np.multiply(self.edot, self.lam, out=a)
        a += self._qddd[i]
        smooth_sign(s, self.phi, out=b)
        b *= self.k
        a += b
        nm = self.nominal
        self.pose[:] = nm.forward_kinematics(q, self.pose)
        M, Cqd, G = nm.dynamics_from_rates(self.pose, qdot)
        t = self.torque
        np.dot(M, a, out=t)
        t += Cqd
        t += G
        t += self._fric_d[i] if self.friction_state == "desired" else nm.friction(qdot)
        return t.copy()

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {"s": self.s.copy(), "pose": self.pose.copy()}


def _law_py(
    qd: np.ndarray,
    qdd: np.ndarray,
    qddd: np.ndarray,
    fric: np.ndarray,
    q: np.ndarray,
    qdot: np.ndarray,
    lam: float,
    k: float,
    phi: float,
    M: np.ndarray,
    Cqd: np.ndarray,
    G: np.ndarray,
    e: np.ndarray,
    edot: np.ndarray,
    s: np.ndarray,
    torque: np.ndarray,
) -> None:
    """SMC's law after the model terms, in place, in the order of
    :meth:`SMC._update_numpy`: e, ė, s = λe + ė, a = (λė + q̈_d) + K tanh(s/φ),
    Γ = ((M a + C q̇) + G) + Γ_f(q̇_d)."""
    a = np.empty(6)
    for j in range(6):
        e[j] = qd[j] - q[j]
        edot[j] = qdd[j] - qdot[j]
        s[j] = e[j] * lam + edot[j]
        a[j] = (edot[j] * lam + qddd[j]) + math.tanh(s[j] / phi) * k
    for j in range(6):
        t = 0.0
        for m in range(6):
            t += M[j, m] * a[m]
        torque[j] = ((t + Cqd[j]) + G[j]) + fric[j]


_LAW: list[Any] = []


def _law_kernel() -> Any:
    """The compiled :func:`_law_py`, or None without numba (loaded at first use)."""
    if not _LAW:
        try:
            import numba
        except ImportError:
            _LAW.append(None)
        else:
            _LAW.append(numba.njit(cache=True)(_law_py))
    return _LAW[0]
