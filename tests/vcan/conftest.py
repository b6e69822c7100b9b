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

import contextlib
import errno
import json
import os
import signal
import socket
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from hil.core.bus import BusSpec
from tests.conformance.test_conformance_nmt_emcy_canopen import heartbeats_of
from tests.integration.test_interop_canopen import (
    WAIT_S,
    canopen_master,
    drive_emulator_process,
    write_run_config,
)

CHANNELS = ("vcan0", "vcan1")
ARPHRD_CAN = 280
CANFD_MTU = 72
# Generous: in the TCG guest a frame takes milliseconds, and a passing wait returns early.
RECV_TIMEOUT_S = 10.0 if os.environ.get("HIL_VCAN_MODE") == "vm" else 2.0

DEMO2_SPEC = BusSpec("socketcan", "vcan0")
DEMO2_NODES = (1, 2)
# the shared drive emulator's lockstep SYNC watchdog (wall time): short, for the SYNC-loss
# test, yet longer than any gap between SYNCs while a node is OPERATIONAL
DEMO2_WATCHDOG_S = 5.0 if os.environ.get("HIL_VCAN_MODE") == "vm" else 1.0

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


class SharedDrives:
    """ONE ``python -m drive_emulator`` (demo2, nodes 1 and 2) on vcan0 for the session:
    every Python start costs 10–20 s in the VM (docs/vcan.md), so the checks of
    test_conformance_socketcan.py and then test_interop_canopen_socketcan.py (which ends
    it with a SYNC loss and reads its report: ``end``) share it; after the last of
    consecutive users it is stopped (``pytest_runtest_teardown``). A process that ended
    by itself fails every later user with its log; after ``end`` or ``stop`` the next
    user gets a new one (only when files are run in another order)."""

    def __init__(self, base: Path) -> None:
        self.base = base
        self.starts = 0
        self.ctx: dict[str, Any] | None = None
        self._stack = contextlib.ExitStack()

    def running(self) -> dict[str, Any]:
        """The process's context (``proc``, ``log``, ``dir``, ``eds``), started if needed."""
        ctx = self.ctx
        if ctx is not None and not ctx["ended"]:
            proc: subprocess.Popen[bytes] = ctx["proc"]
            if proc.poll() is not None:
                pytest.fail(
                    f"the drive emulator ended ({proc.returncode}):\n{ctx['log'].read_text()}"
                )
            return ctx
        self.starts += 1
        out = self.base / f"demo2_{self.starts}"
        out.mkdir(parents=True, exist_ok=True)
        eds = write_run_config(DEMO2_SPEC, out, DEMO2_WATCHDOG_S)
        with canopen_master(DEMO2_SPEC, eds) as (_network, node):  # to see the boot-up
            proc, log = self._stack.enter_context(drive_emulator_process(out))
            node.nmt.wait_for_bootup(WAIT_S)
        self.ctx = {"proc": proc, "log": log, "dir": out, "eds": eds, "ended": False}
        return self.ctx

    def end(self) -> dict[str, Any]:
        """SIGTERM; asserts exit code 0 and returns the process's report (drives.json)."""
        ctx = self.running()
        ctx["ended"] = True
        ctx["proc"].send_signal(signal.SIGTERM)
        assert ctx["proc"].wait(WAIT_S) == 0, ctx["log"].read_text()
        report: dict[str, Any] = json.loads((ctx["dir"] / "drives.json").read_text())
        return report

    def stop(self) -> None:
        """End the process, if running, without judging it (no later test needs it)."""
        if self.ctx is not None and not self.ctx["ended"]:
            self.ctx["ended"] = True
            self._stack.close()

    def close(self) -> None:
        self._stack.close()


def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    """After the last of consecutive tests using ``demo2``, the shared drive emulator
    ends: its nodes 1 and 2 and heartbeats must not be on vcan0 during other tests."""
    uses = "demo2" in getattr(item, "fixturenames", ())
    if uses and (nextitem is None or "demo2" not in getattr(nextitem, "fixturenames", ())):
        shared = getattr(item, "funcargs", {}).get("demo2_drives")  # None: it was skipped
        if shared is not None:
            shared.stop()


@pytest.fixture(scope="session")
def demo2_drives(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SharedDrives]:
    """The session's shared demo2 drive emulator on vcan0 (started by the first user)."""
    _require(need_fd=True)  # (session fixtures come before the per-test autouse check)
    out = os.environ.get("HIL_VCAN_OUT")  # the drive's log and report survive the VM there
    shared = SharedDrives(Path(out) if out else tmp_path_factory.mktemp("demo2"))
    try:
        yield shared
    finally:
        shared.close()


@pytest.fixture
def demo2(demo2_drives: SharedDrives) -> Iterator[dict[str, Any]]:
    """A fresh canopen network and node 1 (``network``, ``node``) on the shared process,
    after an NMT reset of every node: the power-on dictionary and 402 state, and no PDO
    callbacks or subscriptions left over from the test before; ``drives`` to ``end`` it."""
    ctx = demo2_drives.running()
    with canopen_master(DEMO2_SPEC, ctx["eds"]) as (network, node):
        beats = [heartbeats_of(network, n) for n in DEMO2_NODES]
        network.nmt.state = "RESET"
        for q in beats:  # the boot-up frame of each node; heartbeats before it pass
            while q.get(timeout=WAIT_S) != b"\x00":
                pass
        yield {**ctx, "node": node, "network": network, "drives": demo2_drives}
