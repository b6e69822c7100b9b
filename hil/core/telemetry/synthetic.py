"""A seeded synthetic run: every telemetry topic of a 6-axis 2 kHz loop, as arrays.

For tests and ``tools/bench_telemetry.py``: the arrays are generated up front (so the
publish loop measures publishing, not random numbers), published cycle by cycle through
any :class:`~hil.core.telemetry.sink.TelemetrySink`, and kept so that what a recording gives
back can be compared with what was sent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.core.telemetry.sink import TelemetrySink
from protocols.telemetry.schemas import (
    EVENT_KIND,
    ControllerSample,
    DriveState,
    Event,
    PlantTruth,
    TimingSample,
)

TOPICS_PER_CYCLE = ("controller", "timing", "truth")  # plus drive/<n> for each axis


@dataclass
class SyntheticRun:
    """Signals of ``n_cycles`` cycles of an ``n_axes`` machine at period ``period`` (s)."""

    n_cycles: int
    n_axes: int = 6
    period: float = 0.0005
    seed: int = 0

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        n, m = self.n_cycles, self.n_axes
        t = np.arange(n) * self.period
        self.t_ns = np.round(t * 1e9).astype(np.int64)
        w = 2 * np.pi * 0.5
        self.q_d = 0.8 + 0.01 * np.sin(w * t[:, None] + np.arange(m))
        self.q = self.q_d - 1e-5 * rng.standard_normal((n, m))
        self.qdot = 0.01 * w * np.cos(w * t[:, None] + np.arange(m))
        self.e = self.q_d - self.q
        self.e_dot = 1e-4 * rng.standard_normal((n, m))
        self.torque = 2.0 * np.sin(w * t[:, None]) + 0.1 * rng.standard_normal((n, m))
        self.gains = np.clip(np.cumsum(rng.standard_normal((n, m)) * 0.01, axis=0), -1, 1)
        self.x_d = 0.001 * np.sin(w * t[:, None] + np.arange(6))
        self.x = self.x_d + 1e-6 * rng.standard_normal((n, 6))
        self.wake = rng.integers(1_000, 60_000, n)
        self.compute = rng.integers(10_000, 30_000, n)
        self.e2e = self.compute + rng.integers(5_000, 20_000, n)
        self.slack = 500_000 - self.e2e - self.wake
        self.missed = rng.random(n) < 0.01
        self.gain_names = [f"sigma{j + 1}" for j in range(m)]
        # reusable messages: the loop fills them in place, as a real loop would
        self._c = ControllerSample(gain_names=self.gain_names, supervisor_state="RUNNING")
        self._tm = TimingSample()
        self._d = [
            DriveState(node_id=j + 1, mode_display=10, state="OPERATION_ENABLED") for j in range(m)
        ]
        self._p = PlantTruth()

    def topics(self) -> list[str]:
        return ["controller", "timing", "truth"] + [f"drive/{j + 1}" for j in range(self.n_axes)]

    def publish_cycle(self, sink: TelemetrySink, k: int) -> None:
        """Publish every topic of cycle ``k``."""
        t_ns = int(self.t_ns[k])
        c = self._c
        c.cycle = k
        c.q_d[:] = self.q_d[k].tolist()
        c.q[:] = self.q[k].tolist()
        c.qdot[:] = self.qdot[k].tolist()
        c.e[:] = self.e[k].tolist()
        c.e_dot[:] = self.e_dot[k].tolist()
        c.torque[:] = self.torque[k].tolist()
        c.gains[:] = self.gains[k].tolist()
        c.x_d[:] = self.x_d[k].tolist()
        c.x[:] = self.x[k].tolist()
        sink.publish("controller", c, t_ns)
        tm = self._tm
        tm.cycle = k
        tm.wake_latency_ns = int(self.wake[k])
        tm.compute_ns = int(self.compute[k])
        tm.end_to_end_ns = int(self.e2e[k])
        tm.slack_ns = int(self.slack[k])
        tm.missed = bool(self.missed[k])
        sink.publish("timing", tm, t_ns)
        for j, d in enumerate(self._d):
            d.statusword = 0x1027
            d.torque_actual = float(self.torque[k, j])
            d.position = float(self.q[k, j])
            d.velocity = float(self.qdot[k, j])
            sink.publish(f"drive/{j + 1}", d, t_ns)
        p = self._p
        p.pose[:] = self.x[k].tolist()
        p.twist[:] = self.qdot[k, :6].tolist() if self.n_axes >= 6 else [0.0] * 6
        p.q[:] = self.q[k].tolist()
        p.qdot[:] = self.qdot[k].tolist()
        sink.publish("truth", p, t_ns)

    def event(
        self, sink: TelemetrySink, k: int, kind: str, text: str, node: int = 0, code: int = 0
    ) -> None:
        """Publish one event at cycle ``k``."""
        sink.publish(
            "events",
            Event(kind=EVENT_KIND[kind], text=text, node=node, code=code),
            int(self.t_ns[k]),
        )
