"""Frame logs of real vcan traffic written with python-can's loggers and read back.

Frames received from the kernel (with kernel timestamps) are written as a candump
``.log`` (``can.CanutilsLogWriter``) and a Vector ``.asc`` (``can.ASCWriter``) and read
back; what comes back must equal what was received (microsecond timestamps).
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.vcan

TIMESTAMP_TOL_S = 1.5e-6  # both formats print 6 decimals


def _traffic() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b"\x01\x00"),  # NMT
        can.Message(arbitration_id=0x080, is_extended_id=False),  # SYNC
        can.Message(arbitration_id=0x205, is_extended_id=False, data=b"\x0f\x00\x10\x01"),
        can.Message(
            arbitration_id=0x185,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(12)),
        ),
        can.Message(
            arbitration_id=0x186,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=False,
            data=bytes(range(64)),
        ),
        can.Message(
            arbitration_id=0x1ABCDE05,
            is_extended_id=True,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(100, 124)),
        ),
        can.Message(arbitration_id=0x18FF0102, is_extended_id=True, data=b"\xde\xad"),
        can.Message(arbitration_id=0x705, is_extended_id=False, data=b"\x05"),  # heartbeat
    ]


@pytest.fixture
def received(canfd, open_bus, recv) -> list[can.Message]:
    """The traffic as received from the kernel on vcan0 (kernel timestamps)."""
    tx, rx = open_bus("vcan0"), open_bus("vcan0")
    sent = _traffic()
    for msg in sent:
        tx.send(msg)
    got = [recv(rx, f"frame {i}") for i in range(len(sent))]
    assert [m.arbitration_id for m in got] == [m.arbitration_id for m in sent]
    return got


def _same(a: can.Message, b: can.Message) -> bool:
    return a.equals(b, timestamp_delta=TIMESTAMP_TOL_S, check_channel=False)


def test_candump_log_reads_back_equal(received, tmp_path: Path):
    path = tmp_path / "vcan.log"
    with can.CanutilsLogWriter(path) as writer:
        for msg in received:
            writer(msg)

    back = list(can.CanutilsLogReader(path))

    assert len(back) == len(received)
    for want, have in zip(received, back, strict=True):
        assert _same(want, have), (want, have)
        assert have.channel == "vcan0"
    # A candump log is text a human can check against `candump -l` output.
    fd_line = path.read_text().splitlines()[3].split()
    assert fd_line[1:] == ["vcan0", "185##1000102030405060708090A0B", "T"]


def test_asc_log_reads_back_equal(received, tmp_path: Path):
    path = tmp_path / "vcan.asc"
    with can.ASCWriter(path) as writer:
        for msg in received:
            writer(msg)

    back = list(can.ASCReader(path))  # timestamps relative to the first frame

    assert len(back) == len(received)
    t0 = received[0].timestamp
    for want, have in zip(received, back, strict=True):
        rel = can.Message(
            timestamp=want.timestamp - t0,
            arbitration_id=want.arbitration_id,
            is_extended_id=want.is_extended_id,
            is_fd=want.is_fd,
            bitrate_switch=want.bitrate_switch,
            error_state_indicator=want.error_state_indicator,
            is_rx=want.is_rx,
            dlc=want.dlc,
            data=want.data,
        )
        assert _same(rel, have), (rel, have)
        assert have.channel == 0  # "vcan0" is written as ASC channel 1, read as 0
