"""SMC (docs/design.md §3, computed-torque sliding mode, baseline of the MISTRAL experiments).

s = ė + λ e,  Γ = M(q)(q̈_d + λ ė + K tanh(s/φ)) + C(q, q̇) q̇ + G(q) + Γ_f(q̇).

The model terms are evaluated at the *measured* state, so every cycle needs the
measured pose: forward kinematics by Newton warm-started from the previous cycle's
pose, then the twist from J·twist = q̇. This is the expensive law (one FK and one
dynamics evaluation per cycle); it is a baseline and is not held to the AFbSMC budget.
"""

from __future__ import annotations

import numpy as np

from controller_rt.controllers.base import ReferenceTable
from controller_rt.controllers.common import NominalModel, ReferenceController, smooth_sign


class SMC(ReferenceController):
    """Computed-torque sliding mode: λ (1/s), K (m/s²), φ (m/s)."""

    name = "smc"

    def __init__(
        self, nominal: NominalModel, period: float, lam: float, k: float, phi: float
    ) -> None:
        super().__init__(nominal, period)
        if phi <= 0.0:
            raise ValueError(f"boundary layer phi must be positive, got {phi}")
        self.lam = float(lam)
        self.k = float(k)
        self.phi = float(phi)
        self._X0 = nominal.home()
        self.pose = self._X0.copy()
        self._acc = np.zeros(self.n)

    def _prepare(self, ref: ReferenceTable) -> None:
        if ref.pose is not None:
            self._X0 = np.asarray(ref.pose[0], dtype=float).copy()

    def reset(self) -> None:
        self.e[:] = 0.0
        self.edot[:] = 0.0
        self.s[:] = 0.0
        self.torque[:] = 0.0
        self.pose[:] = self._X0

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Computed torque at the measured pose (FK warm-started). Real-time safe."""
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
        M, Cqd, G = nm.dynamics(self.pose, nm.twist(self.pose, qdot))
        t = self.torque
        np.dot(M, a, out=t)
        t += Cqd
        t += G
        t += nm.friction(qdot)
        return t.copy()

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {"s": self.s.copy(), "pose": self.pose.copy()}
