"""The controller of the cyclic synchronous position and velocity modes (docs/design.md §1.7).

In CSP and CSV the drive closes the loop itself (its P/PI cascade); the master's job is
the setpoint stream. :class:`SetpointPassThrough` (preset name ``reference``) sends the
reference of the trajectory one period ahead: the target the master computes from TPDO_k
is latched by the drive at SYNC_{k+1} and acts from t_{k+1} (docs/design.md §1.4), so
cycle k sends q_d(t_{k+1}) in CSP, q̇_d(t_{k+1}) in CSV; the last point is held at the end.
It is the only controller of those modes: the torque laws (SMC, AFbSMC, PD, cascade, …)
run in CST only.
"""

from __future__ import annotations

import numpy as np

from controller_rt.controllers.base import Controller, ReferenceTable
from hil.core.config import SETPOINT_CONTROLLER


class SetpointPassThrough(Controller):
    """Positions (``velocity`` False, CSP) or velocities (True, CSV) of the reference,
    one period ahead, in m or m/s of joint."""

    name = SETPOINT_CONTROLLER

    def __init__(self, n_axes: int, velocity: bool = False) -> None:
        self.velocity = velocity
        self._table = np.zeros((1, n_axes))
        self._out = np.zeros(n_axes)

    def prepare(self, ref: ReferenceTable, period: float) -> None:
        table = ref.qdot if self.velocity else ref.q
        # row k is what cycle k sends: the reference of t_{k+1}, the last row held
        self._table = np.concatenate([table[1:], table[-1:]], axis=0)

    def reset(self) -> None:
        self._out[:] = 0.0

    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        table = self._table
        out = self._out
        out[:] = table[k if k < len(table) else -1]
        return out
