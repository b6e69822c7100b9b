"""What the two processes publish each cycle, on the project's topics.

:class:`ControllerTelemetry` (controller process: ``controller``, ``timing``,
``events``) and :class:`DriveTelemetry` (drive emulator: ``drive/<node>``, ``truth``,
``events``) each keep one message per topic and refill it in place every cycle, so the
cycle allocates no message objects; the sink serializes before returning.
Time stamps: the cycle time t_k = k·T in integer ns (the emulated time base of both
processes, equal in lockstep and realtime alike), so the two sides line up in a
recording.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hil.core.telemetry.sink import NullSink, TelemetrySink
from hil.core.telemetry.zenoh_config import publisher_options
from protocols.telemetry.schemas import (
    EVENT_KIND,
    ControllerSample,
    DriveState,
    Event,
    PlantTruth,
    TimingSample,
)


def make_sink(
    run_id: str, endpoint: str, publisher: str, mode: str = "peer", router: str = ""
) -> TelemetrySink:
    """A Zenoh sink connecting to the recorder at ``endpoint`` (or through ``router``,
    see :func:`hil.core.telemetry.zenoh_config.publisher_options`); a null sink when empty."""
    if not endpoint:
        return NullSink()
    from hil.core.telemetry.zenoh_sink import ZenohSink

    return ZenohSink(run_id, publisher_options(endpoint, mode, router), publisher=publisher)


class _Events:
    def __init__(self, sink: TelemetrySink) -> None:
        self.sink = sink

    def event(self, t_ns: int, kind: str, text: str, node: int = 0, code: int = 0) -> None:
        """One event (not real-time critical: state changes, trips, injections)."""
        self.sink.publish(
            "events", Event(kind=EVENT_KIND[kind], text=text, node=node, code=code), t_ns
        )


class ControllerTelemetry(_Events):
    def __init__(self, sink: TelemetrySink, gain_names: Sequence[str] = ()) -> None:
        super().__init__(sink)
        self._c = ControllerSample(gain_names=list(gain_names), supervisor_state="RUNNING")
        self._t = TimingSample()
        self._enabled = not isinstance(sink, NullSink)

    def cycle(
        self,
        k: int,
        t_ns: int,
        q_d: np.ndarray,
        q: np.ndarray,
        qdot: np.ndarray,
        qdot_d: np.ndarray,
        torque: np.ndarray,
        gains: np.ndarray | None,
        x_d: np.ndarray | None = None,
    ) -> None:
        if not self._enabled:
            return
        c = self._c
        c.cycle = k
        c.q_d[:] = q_d.tolist()
        c.q[:] = q.tolist()
        c.qdot[:] = qdot.tolist()
        c.e[:] = (q_d - q).tolist()
        c.e_dot[:] = (qdot_d - qdot).tolist()
        c.torque[:] = torque.tolist()
        if gains is not None:
            c.gains[:] = gains.tolist()
        if x_d is not None:
            c.x_d[:] = x_d.tolist()
        self.sink.publish("controller", c, t_ns)

    def timing(
        self, k: int, t_ns: int, wake: int, compute: int, e2e: int, slack: int, missed: bool
    ) -> None:
        if not self._enabled:
            return
        tm = self._t
        tm.cycle = k
        tm.wake_latency_ns = wake
        tm.compute_ns = compute
        tm.end_to_end_ns = e2e
        tm.slack_ns = slack
        tm.missed = missed
        self.sink.publish("timing", tm, t_ns)

    @property
    def gain_names(self) -> list[str]:
        return list(self._c.gain_names)

    @gain_names.setter
    def gain_names(self, names: Sequence[str]) -> None:
        """Names of the entries of ``gains`` (set once, before the first cycle)."""
        self._c.gain_names[:] = list(names)

    def supervisor_state(self, state: str) -> None:
        self._c.supervisor_state = state


class DriveTelemetry(_Events):
    def __init__(self, sink: TelemetrySink, nodes: Sequence[int]) -> None:
        super().__init__(sink)
        self._d = {n: DriveState(node_id=n) for n in nodes}
        self._topic = {n: f"drive/{n}" for n in nodes}
        self._p = PlantTruth()
        self._enabled = not isinstance(sink, NullSink)

    def drive(
        self,
        t_ns: int,
        node: int,
        statusword: int,
        mode: int,
        torque: float,
        position: float,
        velocity: float,
        emcy: int,
        fault: bool,
        state: str,
    ) -> None:
        if not self._enabled:
            return
        d = self._d[node]
        d.statusword = statusword
        d.mode_display = mode
        d.torque_actual = torque
        d.position = position
        d.velocity = velocity
        d.emcy_code = emcy
        d.fault = fault
        d.state = state
        self.sink.publish(self._topic[node], d, t_ns)

    def truth(
        self,
        t_ns: int,
        q: np.ndarray,
        qdot: np.ndarray,
        pose: np.ndarray | None,
        twist: np.ndarray | None,
    ) -> None:
        if not self._enabled:
            return
        p = self._p
        p.q[:] = q.tolist()
        p.qdot[:] = qdot.tolist()
        if pose is not None:
            p.pose[:] = pose.tolist()
        if twist is not None:
            p.twist[:] = twist.tolist()
        self.sink.publish("truth", p, t_ns)
