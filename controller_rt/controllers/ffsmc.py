"""FFSMC (docs/design.md §3): Γ = Γ_ff + K s + K_s tanh(s/φ), s = ė + λ e.

The feedforward Γ_ff comes from the nominal model and the reference only, precomputed
in :meth:`prepare`; the feedback is per axis with scalar gains (× I₆).
"""

from __future__ import annotations

import numpy as np

from controller_rt.controllers.base import ReferenceTable
from controller_rt.controllers.common import NominalModel, ReferenceController, smooth_sign


class FFSMC(ReferenceController):
    """Feedforward sliding mode. λ (1/s), K (N·m·s/m), K_s (N·m), φ (m/s)."""

    name = "ffsmc"

    def __init__(
        self,
        nominal: NominalModel,
        period: float,
        lam: float,
        k: float,
        k_s: float,
        phi: float,
    ) -> None:
        super().__init__(nominal, period)
        if phi <= 0.0:
            raise ValueError(f"boundary layer phi must be positive, got {phi}")
        self.lam = float(lam)
        self.k = float(k)
        self.k_s = float(k_s)
        self.phi = float(phi)
        self._ff = np.zeros((1, self.n))

    def _prepare(self, ref: ReferenceTable) -> None:
        self._ff = self.nominal.feedforward(ref)

    def reset(self) -> None:
        self.e[:] = 0.0
        self.edot[:] = 0.0
        self.s[:] = 0.0
        self.torque[:] = 0.0

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Γ_ff[k] + K s + K_s tanh(s/φ). Real-time safe."""
        i = self._errors(k, q, qdot)
        s, t, b = self.s, self.torque, self._buf
        np.multiply(self.e, self.lam, out=s)
        s += self.edot
        np.multiply(s, self.k, out=t)
        smooth_sign(s, self.phi, out=b)
        b *= self.k_s
        t += b
        t += self._ff[i]
        return t.copy()

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {"s": self.s.copy()}
