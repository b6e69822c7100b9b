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


class Controller(ABC):
    """A joint-space controller producing motor torques (N·m) for ``n_axes`` motors."""

    name: str = "controller"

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
