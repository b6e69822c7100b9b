"""The controller interface: measured joints in, motor torques out, once per servo cycle.

``update`` is real-time safe by contract: no I/O, no logging, no allocation beyond small
numpy temporaries, no blocking. Everything that can be computed from the reference
alone (the feedforward) is computed before the run in :meth:`Controller.prepare`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceTable:
    """A sampled joint-space reference, one row per servo cycle.

    ``q``, ``qdot``, ``qddot`` are (N, n) in m, m/s, m/s². ``pose`` (N, 6), when the
    reference is Cartesian, holds X_d so controllers and analysis need no inverse map.
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    pose: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])


#: What the measured velocity handed to :meth:`Controller.update` is (docs/design.md §3, notation):
#: ``"difference"``, the drive's 0x606C, two successive encoder counts differenced over the
#: period, which is the rate at t_k − T/2; ``"instant"``, the true rate at t_k (the
#: in-process loop without the encoder hook).
VELOCITY_MEASUREMENTS = ("difference", "instant")


def desired_rate_as_measured(ref: ReferenceTable, period: float, measurement: str) -> np.ndarray:
    """q̇_d sampled as the measured velocity samples q̇, so that ė = q̇_d − q̇ compares rates
    of the same instant (docs/design.md §3, notation).

    ``"difference"``: (q_d,k − q_d,k−1)/T, the reference differenced exactly as the drive
    differences its counts (the first row keeps q̇_d,0: the drive has no previous count
    either). Paired with q̇_d(t_k) instead, ė carries (T/2)·q̈_d. ``"instant"``: q̇_d as is.
    """
    if measurement not in VELOCITY_MEASUREMENTS:
        raise ValueError(
            f"velocity measurement {measurement!r} is not allowed; allowed: "
            + ", ".join(VELOCITY_MEASUREMENTS)
        )
    qdot = np.ascontiguousarray(ref.qdot, dtype=float)
    if measurement == "instant" or len(ref) < 2:
        return qdot
    out = np.empty_like(qdot)
    out[0] = qdot[0]
    np.subtract(ref.q[1:], ref.q[:-1], out=out[1:])
    out[1:] /= period
    return out


class Controller(ABC):
    """A joint-space controller producing motor torques (N·m) for ``n_axes`` motors.

    ``velocity_measurement`` (one of :data:`VELOCITY_MEASUREMENTS`) says what ``qdot`` of
    :meth:`update` will be; set it before :meth:`prepare`. The default is what the wire
    carries, the drive's count difference.
    """

    name: str = "controller"
    velocity_measurement: str = "difference"

    def prepare(self, ref: ReferenceTable, period: float) -> None:  # noqa: B027
        """Precompute what depends only on the reference (feedforward). Not real-time."""

    @abstractmethod
    def reset(self) -> None:
        """Restore the initial gains and internal states."""

    @abstractmethod
    def update(self, k: int, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Torques for cycle ``k`` from the measured joints. Real-time safe."""

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Internal signals worth recording (adaptive gains, sigma, sliding variable)."""
        return {}
