"""A Foxglove Studio layout for the recordings (import it with Layout → Import).

Plot panels on the message paths of :mod:`protocols.telemetry.schemas` channels
(``/controller.e[0]`` …), a state-transitions panel for the supervisor and drive states,
a log-like table of ``/events`` and the recorder statistics.
"""

from __future__ import annotations

import json
from typing import Any


def _plot(title: str, paths: list[str]) -> dict[str, Any]:
    return {
        "title": title,
        "paths": [{"value": p, "enabled": True, "timestampMethod": "receiveTime"} for p in paths],
        "showLegend": True,
        "legendDisplay": "floating",
        "xAxisVal": "timestamp",
    }


def foxglove_layout(n_axes: int = 6, drive_nodes: list[int] | None = None) -> dict[str, Any]:
    """The layout as a dict (``json.dump`` it)."""
    nodes = drive_nodes if drive_nodes is not None else list(range(1, n_axes + 1))
    ax = range(n_axes)
    config: dict[str, Any] = {
        "Plot!errors": _plot("joint errors e (m)", [f"/controller.e[{j}]" for j in ax]),
        "Plot!torques": _plot("torques Γ (N·m)", [f"/controller.torque[{j}]" for j in ax]),
        "Plot!gains": _plot("adaptive gains", [f"/controller.gains[{j}]" for j in ax]),
        "Plot!timing": _plot(
            "timing (ns)",
            ["/timing.wake_latency_ns", "/timing.compute_ns", "/timing.end_to_end_ns"],
        ),
        "StateTransitions!states": {
            "paths": [{"value": "/controller.supervisor_state", "timestampMethod": "receiveTime"}]
            + [{"value": f"/drive/{n}.state", "timestampMethod": "receiveTime"} for n in nodes]
        },
        "RawMessages!events": {"topicPath": "/events", "expansion": "all"},
        "RawMessages!recorder": {"topicPath": "/recorder/stats", "expansion": "all"},
    }
    layout = {
        "direction": "row",
        "first": {
            "direction": "column",
            "first": "Plot!errors",
            "second": {"direction": "column", "first": "Plot!torques", "second": "Plot!gains"},
            "splitPercentage": 34,
        },
        "second": {
            "direction": "column",
            "first": "Plot!timing",
            "second": {
                "direction": "column",
                "first": "StateTransitions!states",
                "second": {
                    "direction": "row",
                    "first": "RawMessages!events",
                    "second": "RawMessages!recorder",
                },
            },
            "splitPercentage": 34,
        },
        "splitPercentage": 60,
    }
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "layout": layout}


def write_layout(path: str, n_axes: int = 6, drive_nodes: list[int] | None = None) -> str:
    with open(path, "w") as f:
        json.dump(foxglove_layout(n_axes, drive_nodes), f, indent=2)
    return path
