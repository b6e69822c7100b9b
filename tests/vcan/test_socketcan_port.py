"""The raw SocketCAN frame port (hil/core/transport/port.py) on vcan: ``struct
can_frame`` / ``struct canfd_frame`` written and read on python-can's own socket.

A stock python-can SocketCAN bus hears what the port sends, classic and FD at every FD
length with BRS on the PDOs, and the port hears what python-can sends; the socket's
kernel filters stay in force; a burst goes out back to back; and the transport
benchmark's ``--socketcan`` mode runs here (its figures are printed and kept in
HIL_VCAN_OUT, never judged).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.core.transport.frames import FD_LENGTHS
from hil.core.transport.port import SocketCanPort, open_port

pytestmark = pytest.mark.vcan
ROOT = Path(__file__).resolve().parents[2]


def _payload(size: int, salt: int) -> bytes:
    return bytes((31 * i + salt) & 0xFF for i in range(size))


def _recv_n(port: SocketCanPort, n: int) -> list[tuple[int, bytes]]:
    got: list[tuple[int, bytes]] = []
    deadline = time.monotonic() + 10.0
    while len(got) < n and time.monotonic() < deadline:
        got += port.recv(deadline - time.monotonic())
    return got


def test_the_port_sends_classic_services_and_fd_pdos_python_can_reads(canfd, open_bus, recv):
    tx, rx = open_bus("vcan0"), open_bus("vcan0")
    port = open_port(tx)
    assert isinstance(port, SocketCanPort)
    port.send(0x601, b"\x40\x00\x10\x00")  # SDO: classic
    for n in FD_LENGTHS:
        port.send(0x181, _payload(n, n))  # TPDO1: FD with BRS
    got = recv(rx, "the classic SDO")
    assert (got.arbitration_id, bytes(got.data), got.is_fd) == (0x601, b"\x40\x00\x10\x00", False)
    for n in FD_LENGTHS:
        got = recv(rx, f"the {n}-byte FD frame")
        assert (got.arbitration_id, bytes(got.data)) == (0x181, _payload(n, n))
        assert got.is_fd and got.bitrate_switch


def test_the_port_reads_what_python_can_sends(canfd, open_bus):
    tx, rx = open_bus("vcan0"), open_bus("vcan0")
    port = open_port(rx)
    sent = [(0x701, _payload(n, n)) for n in range(9)]
    for can_id, data in sent:
        tx.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))
    for n in FD_LENGTHS:
        tx.send(can.Message(arbitration_id=0x281, is_extended_id=False, is_fd=True,
                            bitrate_switch=True, data=_payload(n, 50 + n)))  # fmt: skip
        sent.append((0x281, _payload(n, 50 + n)))
    tx.send(can.Message(arbitration_id=0x1ABCDE05, is_extended_id=True, data=b"\x01"))
    sent.append((0x80000000 | 0x1ABCDE05, b"\x01"))
    assert _recv_n(port, len(sent)) == sent
    assert port.drain() == []


def test_kernel_filters_stay_in_force_and_a_burst_goes_out_back_to_back(canfd, open_bus):
    tx = open_port(open_bus("vcan0"))
    rx = open_port(
        open_bus("vcan0", can_filters=[{"can_id": 0x080, "can_mask": 0x7FF, "extended": False}])
    )
    tx.begin_burst()
    tx.send(0x201, b"\x0f\x00\x00\x00")
    tx.send(0x080, b"")
    assert rx.drain() == []  # held until flush
    tx.flush()
    assert _recv_n(rx, 1) == [(0x080, b"")]
    assert rx.drain() == []  # the RPDO was filtered by the kernel


def test_transport_benchmark_socketcan_mode_prints_its_figures(canfd):
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "bench_transport.py"), "--socketcan", "vcan0",
         "--frames", "5000"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    print(r.stdout)
    out = os.environ.get("HIL_VCAN_OUT")
    if out:
        (Path(out) / "bench_transport_socketcan.txt").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, r.stderr
    assert "python-can Message" in r.stdout and "raw port (canfd_frame)" in r.stdout
    assert "(5000/5000 received)" in r.stdout
