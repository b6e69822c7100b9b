"""Zenoh session configuration for telemetry: one place where the defaults live.

Default: peer mode on loopback, multicast and gossip scouting off, so nothing leaves the
host and parallel runs (tests) do not discover each other. The recorder listens on
:data:`DEFAULT_ENDPOINT` and publishers connect to it. For several hosts either give a
router (``mode="client"`` or ``"peer"`` with ``connect=("tcp/router:7447",)``) or
explicit listen/connect endpoints; a full Zenoh JSON5 file can be given instead.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class ZenohOptions:
    """How a telemetry process joins Zenoh (all optional; see the module docstring)."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # JSON5 key -> value overrides

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode {self.mode!r} is not one of {MODES}")

    def to_json(self) -> str:
        """Serialize (to hand to a child process)."""
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> ZenohOptions:
        d = json.loads(text)
        d["listen"] = tuple(d.get("listen", ()))
        d["connect"] = tuple(d.get("connect", ()))
        return cls(**d)

    def build(self) -> Any:
        """The ``zenoh.Config`` (zenoh imported here so that importing this is cheap)."""
        import zenoh

        cfg = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if not self.multicast_scouting:
            cfg.insert_json5("scouting/gossip/enabled", "false")
        # An explicit empty list: otherwise a peer listens on a random port on every
        # interface, which is neither needed on loopback nor wanted on a shared host.
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        for key, value in self.extra.items():
            cfg.insert_json5(key, json.dumps(value))
        return cfg


def key_expr(run_id: str, topic: str) -> str:
    """The Zenoh key of ``topic`` in run ``run_id``: ``hil/<run_id>/<topic>``."""
    for name, v in (("run_id", run_id), ("topic", topic)):
        if not v or any(c in v for c in "*$?#") or v.startswith("/") or v.endswith("/"):
            raise ValueError(f"{name} {v!r} is not a valid key part (no * $ ? #, no edge /)")
    return f"hil/{run_id}/{topic}"


EOS_PREFIX = "_eos"  # hil/<run>/_eos/<publisher>: end-of-stream handshake
CONTROL_PREFIX = "_"  # topics starting with "_" are control, not recorded as channels


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/<host>:<port>`` endpoint on a port free right now (tests, parallel runs)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"
