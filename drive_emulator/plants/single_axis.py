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
from hil.core.robots.single_axis import SingleAxesParams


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
        # m_eff / k_α: the reflected mass in torque units (demo2: 59.5 kg / 628 rad/m)
        self.axis_inertia = np.array([a.effective_mass / a.k_alpha for a in ax])
        self._m = [a.effective_mass for a in ax]
        self._fv = [a.viscous for a in ax]
        self._fc = [a.coulomb for a in ax]
        self._fs = [a.stiction for a in ax]
        self._fg = [a.gravity_force for a in ax]
        self._lo = [a.stroke[0] for a in ax]
        self._hi = [a.stroke[1] for a in ax]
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
        # Scalar per-axis arithmetic: for a handful of axes this is several times faster
        # than numpy on tiny arrays, and the step must fit well inside the servo period.
        h = dt / self.substeps
        q = self.q.tolist()
        v = self.v.tolist()
        tq = [float(x) for x in torques]
        brk = [False] * self.n_axes if brake is None else [bool(x) for x in brake]
        vs = self.v_stick
        for i in range(self.n_axes):
            if brk[i]:
                v[i] = 0.0
                continue
            m, fv, fc, fs = self._m[i], self._fv[i], self._fc[i], self._fs[i]
            lo, hi = self._lo[i], self._hi[i]
            static = self.k_alpha[i] * tq[i] + self._fg[i] + self.external_force[i]
            qi, vi = q[i], v[i]
            for _ in range(self.substeps):
                f = static - fv * vi
                if vi > vs or vi < -vs:
                    direction = 1.0 if vi > 0 else -1.0
                    v_new = vi + h * (f - fc * direction) / m
                    # a sliding axis that would reverse within the step sticks instead
                    if v_new * vi < 0.0 and abs(f) <= fs:
                        v_new = 0.0
                elif f > fs or f < -fs:
                    direction = 1.0 if f > 0 else -1.0
                    v_new = vi + h * (f - fc * direction) / m
                else:
                    v_new = 0.0  # stuck: static friction balances f
                vi = v_new
                qi += h * vi
                if qi < lo or qi > hi:  # inelastic hard stop
                    qi = lo if qi < lo else hi
                    vi = 0.0
            q[i], v[i] = qi, vi
        self.q = np.array(q)
        self.v = np.array(v)
        self._t += dt

    def measure(self) -> JointSample:
        return JointSample(self.q.copy(), self.v.copy())
