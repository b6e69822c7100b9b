"""PD with model feedforward for independent ball-screw axes (the foundation controller).

Per axis, joint side: F = m_eff q̈_d + f_v q̇_d + F_c tanh(q̇_d / v_φ) − F_g + K_p e + K_d ė,
motor torque τ = F / k_α. Gains come from a bandwidth ω and damping ζ on the nominal
reflected mass: K_p = m_eff ω², K_d = 2 ζ m_eff ω. The feedforward is computed from
the reference in :meth:`prepare`; :meth:`update` is real-time safe.
"""

from __future__ import annotations

import math

import numpy as np

from controller_rt.controllers.base import Controller, ReferenceTable, desired_rate_as_measured
from hil.core.robots.single_axis import SingleAxesParams


class PdGravityController(Controller):
    name = "pd"

    def __init__(
        self,
        params: SingleAxesParams,
        bandwidth_hz: float = 20.0,
        damping: float = 0.9,
        v_phi: float = 1e-3,
    ) -> None:
        if not bandwidth_hz > 0 or not damping > 0:
            raise ValueError(f"bandwidth_hz={bandwidth_hz}, damping={damping}: both must be > 0")
        ax = params.axes
        self.k_alpha = np.array([a.k_alpha for a in ax])
        self.m = np.array([a.effective_mass for a in ax])
        self.fv = np.array([a.viscous for a in ax])
        self.fc = np.array([a.coulomb for a in ax])
        self.fg = np.array([a.gravity_force for a in ax])
        w = 2 * math.pi * bandwidth_hz
        self.kp = self.m * w * w
        self.kd = 2 * damping * self.m * w
        self.v_phi = v_phi
        self._ff = np.zeros((0, len(ax)))
        self._qd = self._ff
        self._vd = self._ff
        self._out = np.zeros(len(ax))

    def prepare(self, ref: ReferenceTable, period: float) -> None:
        self._qd = ref.q
        self._vd = desired_rate_as_measured(ref, period, self.velocity_measurement)
        force = (
            self.m * ref.qddot + self.fv * ref.qdot + self.fc * np.tanh(ref.qdot / self.v_phi)
        ) - self.fg
        self._ff = force / self.k_alpha

    def hold_torque(self) -> np.ndarray:
        """Torque that holds the axes still against gravity (sent while enabling)."""
        return -self.fg / self.k_alpha

    def reset(self) -> None:
        self._out[:] = 0.0

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        out = self._out
        np.subtract(self._qd[k], q, out=out)
        out *= self.kp
        out += self.kd * (self._vd[k] - qdot)
        out /= self.k_alpha
        out += self._ff[k]
        return out
