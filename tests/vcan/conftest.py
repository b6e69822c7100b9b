"""Fixtures for the real-SocketCAN tests (vcan0 + vcan1).

Every test in this directory is marked ``vcan``. Where the interfaces do not exist (the
project's build machines have no CAN in the kernel) the tests skip with the reason and
the command that runs them (``python3 tools/vcan_run.py``). Under that runner
``HIL_VCAN_REQUIRED=1`` is set, and a missing interface is an error instead: a lane
that silently skipped everything would pass without testing anything.

``HIL_VCAN_MODE`` is ``vm`` when the tests run inside the emulated guest, where
everything is about 20x slower: wait on conditions with generous timeouts
(``RECV_TIMEOUT_S``); a wait that succeeds returns as soon as the frame is there.
"""

from __future__ import annotations

import errno
import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

CHANNELS = ("vcan0", "vcan1")
ARPHRD_CAN = 280
CANFD_MTU = 72
# Generous: in the TCG guest a frame takes milliseconds, and a passing wait returns early.
RECV_TIMEOUT_S = 10.0 if os.environ.get("HIL_VCAN_MODE") == "vm" else 2.0

_RUN_HINT = "run them with `python3 tools/vcan_run.py tests/vcan` (boots a VM if needed)"


def _af_can_problem() -> str | None:
    """Why AF_CAN raw sockets are unavailable, or None when they work."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            return "the kernel has no CAN (AF_CAN errno 97)"
        return f"AF_CAN socket failed: {exc}"
    sock.close()
    return None


def _interface_problem(name: str, need_fd: bool) -> str | None:
    """Why ``name`` is not a usable vcan interface, or None when it is."""
    base = Path("/sys/class/net") / name
    if not base.exists():
        return f"no interface {name}"
    if int((base / "type").read_text()) != ARPHRD_CAN:
        return f"{name} is not a CAN interface"
    if not int((base / "flags").read_text(), 16) & 0x1:
        return f"{name} is down"
    mtu = int((base / "mtu").read_text())
    if need_fd and mtu != CANFD_MTU:
        return f"{name} has mtu {mtu}, CAN FD needs mtu {CANFD_MTU} (ip link set {name} mtu 72)"
    return None


def _problem(need_fd: bool) -> str | None:
    problem = _af_can_problem()
    if problem is None:
        problems = [p for ch in CHANNELS if (p := _interface_problem(ch, need_fd))]
        problem = "; ".join(problems) or None
    return problem


def _require(need_fd: bool) -> None:
    problem = _problem(need_fd)
    if problem is None:
        return
    if os.environ.get("HIL_VCAN_REQUIRED") == "1":
        pytest.fail(f"HIL_VCAN_REQUIRED=1 but SocketCAN is not usable: {problem}")
    pytest.skip(f"needs real SocketCAN vcan0/vcan1: {problem}; {_RUN_HINT}")


@pytest.fixture(autouse=True)
def _vcan_available(request: pytest.FixtureRequest) -> None:
    """Skip (or fail under the runner) vcan-marked tests when vcan0/vcan1 are missing."""
    if request.node.get_closest_marker("vcan") is not None:
        _require(need_fd=False)


@pytest.fixture
def canfd() -> None:
    """Request this in a test that also needs mtu 72 (CAN FD) on both interfaces."""
    _require(need_fd=True)


@pytest.fixture(scope="module")
def canfd_module() -> None:
    """``canfd`` for a module-scoped fixture (module fixtures are set up before the
    function-scoped autouse check, so they must ask themselves)."""
    _require(need_fd=True)


@pytest.fixture
def open_bus() -> Iterator[Callable[..., can.BusABC]]:
    """Factory for python-can SocketCAN buses (kernel sockets); all shut down afterwards.

    ``open_bus(channel, fd=True, **kwargs)`` passes ``kwargs`` (``can_filters``,
    ``receive_own_messages``, ...) to ``can.Bus(interface="socketcan", ...)``.
    """
    opened: list[can.BusABC] = []

    def _open(channel: str = CHANNELS[0], fd: bool = True, **kwargs: Any) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=channel, fd=fd, **kwargs)
        opened.append(bus)
        return bus

    yield _open
    for bus in opened:
        bus.shutdown()


@pytest.fixture
def recv() -> Callable[[can.BusABC, str], can.Message]:
    """``recv(bus, what)``: the next frame on ``bus``; fails naming ``what`` on timeout."""

    def _recv(bus: can.BusABC, what: str) -> can.Message:
        msg = bus.recv(timeout=RECV_TIMEOUT_S)
        if msg is None:
            pytest.fail(f"no frame on {bus.channel_info} within {RECV_TIMEOUT_S} s: {what}")
        return msg

    return _recv
