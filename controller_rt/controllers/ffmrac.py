"""FF-MRAC (docs/design.md §3, the FOEHN paper's proposed law): Γ = K_p(t) e + K_d(t) ė + Γ_ff.

The adaptive laws are those of :mod:`.mrac` passed through the convex projection
operator on vec(K): K̇_p = Π₁ Proj(K_p, Ω eᵀ), K̇_d = Π₂ Proj(K_d, Ω ėᵀ), which keeps
‖K‖_F ≤ K_b. After each explicit Euler step a radial clamp removes the O(T²)
overshoot of the discrete step, so the bound holds exactly in discrete time too.

Bound (corrected): the published K_pb = 10920 and K_db = 68.25 are per-axis gain
magnitudes (1.28 × and 1.21 × the initial 8550 and 56.5), while K_p(0) = 8550·I₆ already
has ‖K_p(0)‖_F = 8550·√6 ≈ 20943. Read literally as Frobenius bounds they would put the
initial gains far outside the set. With ``bound_per_axis = true`` (the preset default)
the Frobenius bound is K_b·√n, the norm of K_b·I_n; false applies K_b as given.
"""

from __future__ import annotations

import numpy as np

from controller_rt.controllers.common import NominalModel, clamp_frobenius, project_frobenius
from controller_rt.controllers.mrac import MRAC


class FFMRAC(MRAC):
    """MRAC with feedforward and projection-bounded gains."""

    name = "ffmrac"
    uses_feedforward = True

    def __init__(
        self,
        nominal: NominalModel,
        period: float,
        kp0: float,
        kd0: float,
        q1: float,
        q2: float,
        pi1: float,
        pi2: float,
        xi: float,
        omega0: float,
        kpb: float,
        kdb: float,
        beta: float,
        bound_per_axis: bool = True,
        error_unit: str = "m",
    ) -> None:
        super().__init__(nominal, period, kp0, kd0, q1, q2, pi1, pi2, xi, omega0, error_unit)
        if beta <= 0.0:
            raise ValueError(f"projection beta must be positive, got {beta}")
        scale = float(np.sqrt(self.n)) if bound_per_axis else 1.0
        self.kpb = float(kpb) * scale
        self.kdb = float(kdb) * scale
        self.beta = float(beta)
        for label, k0, kb in (("K_p", self.kp0, self.kpb), ("K_d", self.kd0, self.kdb)):
            if abs(k0) * np.sqrt(self.n) > kb:
                raise ValueError(
                    f"initial {label} = {k0}·I has Frobenius norm {abs(k0) * np.sqrt(self.n):.6g}"
                    f" above its bound {kb:.6g}"
                )

    def _adapt(self) -> None:
        """K += T Π Proj(K, Ω xᵀ), then clamp to ‖K‖_F ≤ K_b."""
        np.outer(self.omega, self.e, out=self._dK)
        project_frobenius(self.Kp, self._dK, self.kpb, self.beta, out=self._dK2)
        self._dK2 *= self._c1
        self.Kp += self._dK2
        clamp_frobenius(self.Kp, self.kpb)
        np.outer(self.omega, self.edot, out=self._dK)
        project_frobenius(self.Kd, self._dK, self.kdb, self.beta, out=self._dK2)
        self._dK2 *= self._c2
        self.Kd += self._dK2
        clamp_frobenius(self.Kd, self.kdb)

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Γ_ff[k] + K_p(t_k) e + K_d(t_k) ė, then the projected gain step."""
        i = self._feedback(k, q, qdot)
        self.torque += self._ff[i]
        self._adapt()
        return self.torque.copy()
