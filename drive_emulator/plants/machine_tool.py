"""Plants for the 2-DOF parallel machine tool and the single-axis lifting system (docs/design.md
§2.2).

Both integrate the joint coordinates directly (the 2-DOF forward kinematics is closed
form, so no pose integration is needed) with fixed-step RK4, ``substeps`` steps per call
of :meth:`step`, in plain floats because numpy's per-call overhead dominates 2×2 algebra.
The models live in :mod:`hil.core.robots.machine_tool`; these classes add state, time, the
holding brake and the :class:`Plant` interface. There are no random effects: the seed of
:meth:`reset` only reseeds a generator kept for interface symmetry (and the ripple phases
of the drive-side stage), so runs are deterministic for a seed.

Both take the shared drive-side stage (``drive_side``: current loop, ripple and cogging,
transport delay, encoder resolution, compliance; docs/design.md §2.4), off by default: the
machine-tool presets are similitude pairs (§7), and those effects' time constants would
need their own scaling laws before the scaled machine could carry them.
"""

from __future__ import annotations

import logging

import numpy as np

from drive_emulator.plants.base import JointSample, Plant, PlantTruth
from drive_emulator.plants.drive_side import DriveSide, DriveSideEffects
from hil.core.robots.machine_tool import (
    LiftingAxisParams,
    MachineToolParams,
    accel_fast,
    forward,
    lifting_accel,
)

logger = logging.getLogger(__name__)


def _check_torques(torques: np.ndarray, n: int) -> np.ndarray:
    t = np.asarray(torques, dtype=float)
    if t.shape != (n,):
        raise ValueError(f"torques must have shape ({n},), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"torques must be finite, got {t}")
    return t


class MachineToolPlant(Plant):
    """The 2-DOF gantry: sliders q₁, q₂ (m) driven by screw motors (torques in N·m)."""

    n_axes = 2

    def __init__(
        self,
        params: MachineToolParams,
        q0: np.ndarray | None = None,
        drive_side: DriveSideEffects | None = None,
    ) -> None:
        self.params = params
        self.q0 = params.home_q if q0 is None else np.asarray(q0, dtype=float).copy()
        if self.q0.shape != (2,):
            raise ValueError(f"q0 must have shape (2,), got {self.q0.shape}")
        forward(params, self.q0)  # refuses an unreachable start
        self.k_alpha = np.full(2, params.n)
        self.rated_torque = np.full(2, params.rated_torque)
        self.max_torque = np.full(2, params.max_torque)
        self.drive_side = DriveSide(
            drive_side or DriveSideEffects(), self.k_alpha, np.full(2, params.n)
        )
        self._x = [0.0] * 4
        self._t = 0.0
        self.reset(0)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self.drive_side.reset(seed)
        self._x = [float(self.q0[0]), float(self.q0[1]), 0.0, 0.0]
        self._t = 0.0

    def step(self, torques: np.ndarray, dt: float, brake: np.ndarray | None = None) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        tq = _check_torques(torques, 2)
        if self.drive_side.torque_side:
            x = self._x
            tq = self.drive_side.torque(tq, np.array(x[:2]), np.array(x[2:]), dt)
        p = self.params
        u1, u2 = p.n * float(tq[0]), p.n * float(tq[1])
        l1 = bool(brake[0]) if brake is not None else False
        l2 = bool(brake[1]) if brake is not None else False
        q1, q2, v1, v2 = self._x
        if l1:
            v1 = 0.0
        if l2:
            v2 = 0.0
        h = dt / p.substeps
        for _ in range(p.substeps):
            a1, b1 = accel_fast(p, q1, q2, v1, v2, u1, u2, l1, l2)
            k1 = (v1, v2, a1, b1)
            a2, b2 = accel_fast(
                p, q1 + 0.5 * h * k1[0], q2 + 0.5 * h * k1[1],
                v1 + 0.5 * h * a1, v2 + 0.5 * h * b1, u1, u2, l1, l2,
            )  # fmt: skip
            k2 = (v1 + 0.5 * h * a1, v2 + 0.5 * h * b1, a2, b2)
            a3, b3 = accel_fast(
                p, q1 + 0.5 * h * k2[0], q2 + 0.5 * h * k2[1],
                v1 + 0.5 * h * a2, v2 + 0.5 * h * b2, u1, u2, l1, l2,
            )  # fmt: skip
            k3 = (v1 + 0.5 * h * a2, v2 + 0.5 * h * b2, a3, b3)
            a4, b4 = accel_fast(
                p, q1 + h * k3[0], q2 + h * k3[1], v1 + h * a3, v2 + h * b3, u1, u2, l1, l2
            )
            k4 = (v1 + h * a3, v2 + h * b3, a4, b4)
            s = h / 6.0
            q1 += s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            q2 += s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            v1 += s * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            v2 += s * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self._x = [q1, q2, v1, v2]
        self._t += dt

    def measure(self) -> JointSample:
        x = self._x
        q = np.array([x[0], x[1]])
        if self.drive_side.measure_side:
            q = self.drive_side.measured(q).copy()
        return JointSample(q=q, qdot=np.array([x[2], x[3]]))

    def truth(self) -> PlantTruth:
        x = self._x
        s = JointSample(q=np.array([x[0], x[1]]), qdot=np.array([x[2], x[3]]))
        # pose as in ReferenceTable: platform centre (x, y) in the first two of six columns
        pose = np.zeros(6)
        pose[:2] = forward(self.params, s.q)
        return PlantTruth(t=self._t, q=s.q, qdot=s.qdot, pose=pose)

    @property
    def time(self) -> float:
        return self._t


class LiftingAxisPlant(Plant):
    """One vertical screw axis carrying a constant gravity load (q up, in m).

    ``q0``, ``v0``: the state :meth:`reset` returns to (an axis already moving at ``v0``
    lets a test start in the linear regime the root computation describes).
    """

    n_axes = 1

    def __init__(
        self,
        params: LiftingAxisParams,
        q0: float | None = None,
        v0: float = 0.0,
        drive_side: DriveSideEffects | None = None,
    ) -> None:
        self.params = params
        self.q0 = params.home_q if q0 is None else float(q0)
        self.v0 = float(v0)
        self.k_alpha = np.array([params.n])
        self.rated_torque = np.array([params.rated_torque])
        self.max_torque = np.array([params.max_torque])
        self.drive_side = DriveSide(
            drive_side or DriveSideEffects(), self.k_alpha, np.array([params.n])
        )
        self._q = self.q0
        self._v = 0.0
        self._t = 0.0
        self.reset(0)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self.drive_side.reset(seed)
        self._q, self._v, self._t = self.q0, self.v0, 0.0

    def step(self, torques: np.ndarray, dt: float, brake: np.ndarray | None = None) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        tq = _check_torques(torques, 1)
        if self.drive_side.torque_side:
            tq = self.drive_side.torque(tq, np.array([self._q]), np.array([self._v]), dt)
        self._t += dt
        if brake is not None and bool(brake[0]):
            self._v = 0.0
            return
        p = self.params
        u = p.n * float(tq[0])
        q, v = self._q, self._v
        h = dt / p.substeps
        for _ in range(p.substeps):
            a1 = lifting_accel(p, v, u)
            a2 = lifting_accel(p, v + 0.5 * h * a1, u)
            a3 = lifting_accel(p, v + 0.5 * h * a2, u)
            a4 = lifting_accel(p, v + h * a3, u)
            q += h * (v + h * (a1 + a2 + a3) / 6.0)
            v += h * (a1 + 2.0 * a2 + 2.0 * a3 + a4) / 6.0
        self._q, self._v = q, v

    def measure(self) -> JointSample:
        q = np.array([self._q])
        if self.drive_side.measure_side:
            q = self.drive_side.measured(q).copy()
        return JointSample(q=q, qdot=np.array([self._v]))

    @property
    def time(self) -> float:
        return self._t
