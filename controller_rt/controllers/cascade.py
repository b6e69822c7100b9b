"""Per-axis cascade P–PI position controller with velocity feedforward (docs/design.md §3).

This is the machine-tool controller of the similitude study. Everything acts on the
motor side, θ = n q (rad), per axis:

    ω_c,k = K_p (θ_d,k − θ_k) + K_vff θ̇_d,k              position loop P (rad/s)
    ω_k   = (θ_k − θ_{k−1}) / T                           D(z) = (z − 1)/(T z)
    e_k   = ω_c,k − ω_k
    s_k   = s_{k−1} + e_k                                 z/(z − 1)
    i_k   = K_v e_k + T I_v s_k                           G_v(z) = K_v + T I_v z/(z − 1)
    τ_k   = K_t i_k                                       current loop ≈ 1

Units (decided here, docs/design.md §3 gives only the numbers): K_p in 1/s (the same value on the
joint side, since θ = n q is linear), K_v in A·s/rad, I_v in A/rad, K_vff dimensionless,
K_t in N·m/A. These are the units the control-side similitude laws of docs/design.md §7 assume
(λ_θ̇ λ_Kv = λ_i, λ_θ̇ λ_Iv λ_t = λ_i, λ_θc λ_Kp = λ_θ̇, λ_θc λ_Kvff = λ_t λ_θ̇).

The velocity is the backward difference of the measured position, as in the published
discrete form, so the measured velocity passed to :meth:`update` is ignored unless
``velocity_source="measured"``. The integrator can be preloaded with a holding torque
(the drive holds the axis before the motion starts), which removes the gravity drop at
start-up without changing the control law.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from controller_rt.controllers.base import Controller, ReferenceTable

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CascadeGains:
    """One gain group, motor side: K_p (1/s), K_v (A·s/rad), I_v (A/rad), K_vff (1)."""

    kp: float
    kv: float
    iv: float
    kvff: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp", "kv", "iv"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"cascade gain {name} = {v} must be finite and positive")
        if not (np.isfinite(self.kvff) and self.kvff >= 0):
            raise ValueError(f"cascade gain kvff = {self.kvff} must be finite and >= 0")


#: The published gain groups (docs/design.md §3); the high-gain group keeps K_v and I_v.
PUBLISHED_GAINS = CascadeGains(kp=100.0, kv=0.8, iv=67.0, kvff=1.0)
HIGH_GAINS = CascadeGains(kp=500.0, kv=0.8, iv=67.0, kvff=1.0)


class CascadePPI(Controller):
    """Cascade P–PI with velocity feedforward, one loop per axis, output motor torque.

    Args:
        screw_ratio: n per axis (rad/m), θ = n q.
        torque_constant: K_t per axis (N·m/A).
        gains: the gain group (same on every axis).
        initial_torque: holding torque per axis (N·m) the integrator starts from.
        velocity_source: ``"difference"`` (D(z), default) or ``"measured"`` (drive velocity).
    """

    name = "cascade"

    def __init__(
        self,
        screw_ratio: np.ndarray | float,
        torque_constant: np.ndarray | float,
        gains: CascadeGains = PUBLISHED_GAINS,
        initial_torque: np.ndarray | float | None = None,
        velocity_source: str = "difference",
    ) -> None:
        n_b, kt_b, tau0_b = np.broadcast_arrays(
            np.atleast_1d(np.asarray(screw_ratio, dtype=float)),
            np.atleast_1d(np.asarray(torque_constant, dtype=float)),
            np.atleast_1d(
                np.asarray(0.0 if initial_torque is None else initial_torque, dtype=float)
            ),
        )
        self.n, self.kt, self.initial_torque = n_b.copy(), kt_b.copy(), tau0_b.copy()
        if np.any(self.n <= 0) or np.any(self.kt <= 0):
            raise ValueError(f"screw_ratio {self.n} and torque_constant {self.kt} must be positive")
        if velocity_source not in ("difference", "measured"):
            raise ValueError(
                f"velocity_source {velocity_source!r}: expected 'difference' or 'measured'"
            )
        self.gains = gains
        self.velocity_source = velocity_source
        self.n_axes = int(self.n.shape[0])
        self.period = 0.0
        self._theta_d = np.zeros((0, self.n_axes))
        self._omega_ff = np.zeros((0, self.n_axes))
        self._s = np.zeros(self.n_axes)
        self._theta_prev = np.zeros(self.n_axes)
        self._first = True
        self._e = np.zeros(self.n_axes)
        self._i = np.zeros(self.n_axes)

    def prepare(self, ref: ReferenceTable, period: float) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        if ref.q.shape[1] != self.n_axes:
            raise ValueError(f"reference has {ref.q.shape[1]} axes, controller {self.n_axes}")
        self.period = float(period)
        self._theta_d = ref.q * self.n
        self._omega_ff = self.gains.kvff * ref.qdot * self.n
        self.reset()

    def reset(self) -> None:
        g = self.gains
        # s chosen so that T I_v s K_t = initial torque at zero error
        if self.period > 0:
            self._s = self.initial_torque / (self.kt * self.period * g.iv)
        else:
            self._s = np.zeros(self.n_axes)
        self._first = True
        self._theta_prev = np.zeros(self.n_axes)
        self._e = np.zeros(self.n_axes)
        self._i = np.zeros(self.n_axes)

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Torques (N·m) for cycle k. Real-time safe: fixed-size numpy arithmetic only."""
        g = self.gains
        theta = self.n * q
        if self.velocity_source == "measured":
            omega = self.n * qdot
        elif self._first:
            # no previous sample for D(z) yet: start from the drive's velocity
            omega = self.n * qdot
        else:
            omega = (theta - self._theta_prev) / self.period
        self._first = False
        self._theta_prev = theta
        e = g.kp * (self._theta_d[k] - theta) + self._omega_ff[k] - omega
        self._s = self._s + e
        self._e = e
        self._i = g.kv * e + self.period * g.iv * self._s
        return np.asarray(self.kt * self._i)

    def diagnostics(self) -> dict[str, np.ndarray]:
        return {"velocity_error": self._e.copy(), "current": self._i.copy()}
