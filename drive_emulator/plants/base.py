"""The plant interface every emulated mechanism implements.

A plant is pure, seeded dynamics in SI units on the joint (load) side: joint coordinates
q are leg lengths or slider positions in metres, torques are motor torques in N·m. The
drives own everything that is not mechanics: encoder and torque quantization, the
velocity estimate, limits, the brake and the 402 state machine. The plant advances one
servo period per :meth:`Plant.step` and substeps internally.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


@dataclass
class JointSample:
    """True joint state at one instant (metres, metres per second)."""

    q: np.ndarray
    qdot: np.ndarray


@dataclass
class PlantTruth:
    """Ground truth only an emulator has: the mechanism's own state, for telemetry."""

    t: float
    q: np.ndarray
    qdot: np.ndarray
    pose: np.ndarray | None = None
    twist: np.ndarray | None = None
    extra: dict[str, float] = field(default_factory=dict)


class Plant(ABC):
    """One mechanism driven by ``n_axes`` motors.

    Subclasses declare per-axis motor constants so that the drive can convert between
    SI and drive units: ``k_alpha`` (motor angle per joint metre, rad/m) and
    ``rated_torque`` / ``max_torque`` (N·m), and optionally ``axis_inertia`` and
    ``max_speed_rpm`` for the drives' motion objects.
    """

    n_axes: int
    k_alpha: np.ndarray
    rated_torque: np.ndarray
    max_torque: np.ndarray
    #: nominal inertia each motor moves, N·m per m/s² of its joint (the diagonal of the
    #: joint-space mass matrix at rest without payload): what the drive tunes its CSP/CSV
    #: cascade on (docs/design.md §1.7); None: the drive assumes one
    axis_inertia: np.ndarray | None = None
    #: max motor speed per axis (rpm, the drives' 0x6080); None: not declared, no limit
    max_speed_rpm: np.ndarray | None = None

    @abstractmethod
    def reset(self, seed: int) -> None:
        """Return to the initial state; every random effect is re-seeded from ``seed``."""

    @abstractmethod
    def step(self, torques: np.ndarray, dt: float, brake: np.ndarray | None = None) -> None:
        """Advance by ``dt`` under motor torques held constant (zero-order hold).

        ``brake[i]`` true means axis i's holding brake is engaged: the axis is held
        still whatever its torque (a spring-damper clamp or an exact lock).
        """

    @abstractmethod
    def measure(self) -> JointSample:
        """The true joint position and velocity now (the drive quantizes them)."""

    def truth(self) -> PlantTruth:
        """Ground truth for telemetry; plants with a pose override this."""
        s = self.measure()
        return PlantTruth(t=self.time, q=s.q.copy(), qdot=s.qdot.copy())

    @property
    @abstractmethod
    def time(self) -> float:
        """Emulated time in seconds since reset."""
