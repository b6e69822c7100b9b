"""One-process closed loop without the wire: plant and controller stepped directly.

This is the reference against which the two-process runs are compared (benchmarks,
fidelity studies, LPE checks). It reproduces the synchronous cycle of docs/design.md §1.4
exactly: at cycle k the drive samples the plant and applies the torque computed at
cycle k−1 (one-cycle delay), then the plant evolves over one period under it.
Drive-side quantization is the caller's business (pass ``measure``); the controller is told
what the velocity it gets is (the hook's count difference, or the true rate without one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller_rt.controllers.base import Controller, ReferenceTable
from drive_emulator.plants.base import Plant


@dataclass
class ClosedLoopLog:
    """Per-cycle signals of a run: measured joints, commanded torques, the reference."""

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    torque: np.ndarray
    q_d: np.ndarray


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    ref: ReferenceTable,
    period: float,
    seed: int = 0,
    n_cycles: int | None = None,
    measure: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    on_cycle: Callable[[int, Plant], None] | None = None,
    velocity: str | None = None,
) -> ClosedLoopLog:
    """Run ``n_cycles`` (default: the whole reference) with the one-cycle torque delay.

    ``velocity`` is what the measured velocity is (``"difference"`` or ``"instant"``,
    :data:`~controller_rt.controllers.base.VELOCITY_MEASUREMENTS`); by default the true
    rate (``"instant"``) without ``measure``, the drive's count difference with it.
    """
    n = len(ref) if n_cycles is None else n_cycles
    if n > len(ref):
        raise ValueError(f"n_cycles={n} exceeds the reference length {len(ref)}")
    plant.reset(seed)
    if velocity is None:
        velocity = "instant" if measure is None else "difference"
    controller.velocity_measurement = velocity
    controller.prepare(ref, period)
    controller.reset()
    m = plant.n_axes
    log = ClosedLoopLog(
        t=ref.t[:n].copy(),
        q=np.zeros((n, m)),
        qdot=np.zeros((n, m)),
        torque=np.zeros((n, m)),
        q_d=ref.q[:n].copy(),
    )
    applied = np.zeros(m)
    for k in range(n):
        if on_cycle is not None:
            on_cycle(k, plant)
        s = plant.measure()
        q, qdot = (s.q, s.qdot) if measure is None else measure(s.q, s.qdot)
        log.q[k] = q
        log.qdot[k] = qdot
        # The torque latched before this SYNC is applied now; the new command waits
        # for the next SYNC, as on the wire.
        command = np.clip(controller.update(k, q, qdot), -plant.max_torque, plant.max_torque)
        log.torque[k] = applied
        plant.step(applied, period)
        applied = command
    return log
