"""Independent ball-screw axes (the foundation plant).

Per axis, on the joint side: m_eff q̈ = k_α τ − f_v q̇ − F_c(q̇, F) + F_g + F_ext, with
m_eff = m + J_m k_α². Dry friction is a Karnopp stick-slip switch: inside a small
velocity band the axis sticks while the other forces stay below the breakaway force,
so stiction holds without chattering. Hard stops at the stroke ends are inelastic.
Explicit substeps (semi-implicit Euler) per servo period.
"""

from __future__ import annotations

import numpy as np

from drive_emulator.plants.base import JointSample, Plant
from hil.robots.single_axis import SingleAxesParams


class SingleAxesPlant(Plant):
    """``n`` uncoupled axes sharing one clock."""

    def __init__(self, params: SingleAxesParams, substeps: int = 8, v_stick: float = 1e-4):
        if substeps < 1:
            raise ValueError(f"substeps = {substeps}, must be >= 1")
        self.params = params
        self.substeps = substeps
        self.v_stick = v_stick
        ax = params.axes
        self.n_axes = len(ax)
        self.k_alpha = np.array([a.k_alpha for a in ax])
        self.rated_torque = np.array([a.rated_torque for a in ax])
        self.max_torque = np.array([a.max_torque for a in ax])
        self._m = np.array([a.effective_mass for a in ax])
        self._fv = np.array([a.viscous for a in ax])
        self._fc = np.array([a.coulomb for a in ax])
        self._fs = np.array([a.stiction for a in ax])
        self._fg = np.array([a.gravity_force for a in ax])
        self._lo = np.array([a.stroke[0] for a in ax])
        self._hi = np.array([a.stroke[1] for a in ax])
        self.external_force = np.zeros(self.n_axes)
        self.q = np.zeros(self.n_axes)
        self.v = np.zeros(self.n_axes)
        self._t = 0.0

    def reset(self, seed: int) -> None:
        # no random effect in this plant; the seed is accepted for the common interface
        self.q[:] = 0.0
        self.v[:] = 0.0
        self.external_force[:] = 0.0
        self._t = 0.0

    @property
    def time(self) -> float:
        return self._t

    def step(self, torques: np.ndarray, dt: float, brake: np.ndarray | None = None) -> None:
        h = dt / self.substeps
        drive = self.k_alpha * np.asarray(torques, dtype=float)
        for _ in range(self.substeps):
            f = drive + self._fg + self.external_force - self._fv * self.v
            moving = np.abs(self.v) > self.v_stick
            breaking = np.abs(f) > self._fs
            slip = moving | breaking
            direction = np.where(moving, np.sign(self.v), np.sign(f))
            a = np.where(slip, (f - self._fc * direction) / self._m, 0.0)
            v_new = np.where(slip, self.v + h * a, 0.0)
            # a sliding axis that would reverse within the step sticks instead of chattering
            v_new = np.where(moving & (np.sign(v_new) != np.sign(self.v)) & ~breaking, 0.0, v_new)
            if brake is not None:
                v_new = np.where(brake, 0.0, v_new)
            self.v = v_new
            self.q = self.q + h * self.v
            hit = (self.q < self._lo) | (self.q > self._hi)
            if hit.any():
                self.q = np.clip(self.q, self._lo, self._hi)
                self.v = np.where(hit, 0.0, self.v)
        self._t += dt

    def measure(self) -> JointSample:
        return JointSample(self.q.copy(), self.v.copy())
