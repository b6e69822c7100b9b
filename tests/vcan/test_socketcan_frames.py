"""Frames through the kernel's SocketCAN on vcan: CAN FD, classic CAN, bus isolation.

What these pin down for the drive emulator and the master, which will talk over the
same python-can ``socketcan`` interface: a 12-byte TPDO and a 64-byte frame arrive
intact with their bit-rate-switch flag; classic frames (standard, extended, remote)
arrive intact; a classic-only socket never sees CAN FD frames; vcan0 and vcan1 are
two separate buses (the two-bus layout of docs/design.md §1.6).
"""

from __future__ import annotations

import can
import pytest

pytestmark = pytest.mark.vcan


def _payload(size: int, salt: int) -> bytes:
    return bytes((31 * i + salt) & 0xFF for i in range(size))


@pytest.mark.parametrize("size", [12, 64])
@pytest.mark.parametrize("brs", [True, False])
@pytest.mark.parametrize("extended", [False, True])
def test_canfd_frame_round_trips_with_its_flags(canfd, open_bus, recv, size, brs, extended):
    tx, rx = open_bus("vcan0"), open_bus("vcan0")
    can_id = 0x1ABCDE05 if extended else 0x185
    sent = can.Message(
        arbitration_id=can_id,
        is_extended_id=extended,
        is_fd=True,
        bitrate_switch=brs,
        data=_payload(size, can_id),
    )
    tx.send(sent)

    got = recv(rx, f"{size}-byte FD frame")

    assert got.arbitration_id == can_id
    assert got.is_extended_id is extended
    assert got.is_fd is True
    assert got.bitrate_switch is brs
    assert got.error_state_indicator is False
    assert got.dlc == size
    assert bytes(got.data) == sent.data
    assert got.channel == "vcan0"
    # python-can reports is_rx=False for every frame made on this host (the kernel sets
    # MSG_DONTROUTE on locally originated frames): on vcan that is all traffic.
    assert got.is_rx is False
    # The sender's own socket does not get its frame back (receive_own_messages=False).
    assert tx.recv(timeout=0) is None


def test_classic_frames_round_trip_in_order(open_bus, recv):
    tx, rx = open_bus("vcan0", fd=False), open_bus("vcan0", fd=False)
    sent = [
        can.Message(arbitration_id=0x080, is_extended_id=False),  # SYNC, no data
        *(
            can.Message(arbitration_id=0x200 + n, is_extended_id=False, data=_payload(n, n))
            for n in range(1, 9)
        ),
        can.Message(arbitration_id=0x18FF0102, is_extended_id=True, data=_payload(8, 3)),
        can.Message(arbitration_id=0x705, is_extended_id=False, is_remote_frame=True, dlc=1),
    ]
    for msg in sent:
        tx.send(msg)

    got = [recv(rx, f"classic frame {i}") for i in range(len(sent))]

    for want, have in zip(sent, got, strict=True):
        assert have.is_fd is False
        assert have.channel == "vcan0"
        assert want.equals(
            have, timestamp_delta=None, check_channel=False, check_direction=False
        ), (want, have)
    # Kernel receive timestamps are monotonic over the burst.
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps)


def test_classic_socket_drops_fd_frames_and_cannot_send_them(canfd, open_bus, recv):
    fd_tx = open_bus("vcan0", fd=True)
    classic = open_bus("vcan0", fd=False)
    fd_rx = open_bus("vcan0", fd=True)
    fd_tx.send(
        can.Message(arbitration_id=0x185, is_extended_id=False, is_fd=True, data=_payload(12, 1))
    )
    fd_tx.send(can.Message(arbitration_id=0x080, is_extended_id=False))  # classic marker

    # The classic socket's first frame is the marker: the kernel dropped the FD frame.
    first = recv(classic, "classic marker after an FD frame")
    assert (first.arbitration_id, first.is_fd) == (0x080, False)
    # An FD socket on the same bus got both, in order.
    assert [(m.arbitration_id, m.is_fd) for m in (recv(fd_rx, "FD"), recv(fd_rx, "marker"))] == [
        (0x185, True),
        (0x080, False),
    ]
    with pytest.raises(can.CanError):
        classic.send(
            can.Message(
                arbitration_id=0x205, is_extended_id=False, is_fd=True, data=_payload(12, 2)
            )
        )


def test_vcan0_and_vcan1_are_separate_buses(open_bus, recv):
    rx0, rx1 = open_bus("vcan0"), open_bus("vcan1")
    tx0, tx1 = open_bus("vcan0"), open_bus("vcan1")
    tx0.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"bus0"))
    tx1.send(can.Message(arbitration_id=0x184, is_extended_id=False, data=b"bus1"))
    # A last frame on each bus, sent after everything else: once it has arrived,
    # anything else that was going to arrive on that socket is already queued.
    tx0.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b"\x00"))
    tx1.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b"\x01"))

    got0 = [recv(rx0, "vcan0 frame"), recv(rx0, "vcan0 end marker")]
    got1 = [recv(rx1, "vcan1 frame"), recv(rx1, "vcan1 end marker")]

    assert [(m.arbitration_id, bytes(m.data), m.channel) for m in got0] == [
        (0x181, b"bus0", "vcan0"),
        (0x080, b"\x00", "vcan0"),
    ]
    assert [(m.arbitration_id, bytes(m.data), m.channel) for m in got1] == [
        (0x184, b"bus1", "vcan1"),
        (0x080, b"\x01", "vcan1"),
    ]
    assert rx0.recv(timeout=0) is None
    assert rx1.recv(timeout=0) is None
