"""Kernel receive filters (CAN_RAW_FILTER) as a CANopen drive node would set them.

A drive node N only needs its RPDO1 (0x200+N), its SDO request (0x600+N), NMT (0x000)
and SYNC (0x080). python-can's ``can_filters`` on the socketcan interface installs
them in the kernel; the test checks the filter the kernel holds and that the socket
receives exactly the matching frames of a mixed burst, in order, with matching counts.
"""

from __future__ import annotations

import random
import socket
import struct
from collections import Counter

import can
import pytest

pytestmark = pytest.mark.vcan

NODE = 5
WANTED = (0x200 + NODE, 0x600 + NODE, 0x000, 0x080)
CAN_EFF_FLAG = 0x80000000
SEED = 20261213


def _burst(rng: random.Random, n: int) -> list[can.Message]:
    """A mixed burst: CANopen traffic of nodes 1..6, 29-bit look-alikes, FD frames."""
    ids = [0x000, 0x080]
    for node in range(1, 7):
        ids += [
            0x080 + node,
            0x180 + node,
            0x200 + node,
            0x280 + node,
            0x580 + node,
            0x600 + node,
            0x700 + node,
        ]
    frames = []
    for i in range(n):
        can_id = rng.choice(ids)
        extended = rng.random() < 0.1  # same number as a wanted COB-ID, but 29-bit
        fd = rng.random() < 0.3
        size = rng.choice([12, 16, 24]) if fd else rng.randrange(0, 9)
        frames.append(
            can.Message(
                arbitration_id=can_id,
                is_extended_id=extended,
                is_fd=fd,
                bitrate_switch=fd,
                data=bytes((i + k) & 0xFF for k in range(size)),
            )
        )
    # Close with a frame that passes the filter: once it is received, every earlier
    # matching frame is already in the socket's queue.
    frames.append(can.Message(arbitration_id=0x080, is_extended_id=False, data=b"\xee"))
    return frames


def _passes(msg: can.Message) -> bool:
    """The acceptance rule of the filters below: 11-bit id and one of WANTED."""
    return not msg.is_extended_id and msg.arbitration_id in WANTED


def _kernel_filters(bus: can.BusABC) -> list[tuple[int, int]]:
    """The (can_id, can_mask) pairs the kernel holds for the bus's raw socket."""
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]  # SocketcanBus
    raw = sock.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8 * 16)
    words = struct.unpack(f"={len(raw) // 4}I", raw)
    return list(zip(words[0::2], words[1::2], strict=True))


def test_node_filter_receives_exactly_its_cob_ids(canfd, open_bus, recv):
    filters = [{"can_id": cob, "can_mask": 0x7FF, "extended": False} for cob in WANTED]
    node = open_bus("vcan0", can_filters=filters)
    everything = open_bus("vcan0")
    tx = open_bus("vcan0")
    # 150 frames: a socket holds about 270 queued frames in the default receive buffer
    # (212992 B) and silently drops the rest; measured: 278 of a 301-frame burst arrived.
    sent = _burst(random.Random(SEED), 150)
    expected = [m for m in sent if _passes(m)]
    assert 0 < len(expected) < len(sent) // 2  # the burst really is mixed

    # The filter lives in the kernel: 11-bit match on the id, EFF flag in the mask.
    assert _kernel_filters(node) == [(cob, 0x7FF | CAN_EFF_FLAG) for cob in WANTED]

    for msg in sent:
        tx.send(msg)
    got_all = [recv(everything, f"unfiltered frame {i}") for i in range(len(sent))]
    got = [recv(node, f"filtered frame {i}") for i in range(len(expected))]

    assert node.recv(timeout=0) is None  # nothing beyond the matching frames
    key = lambda m: (m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data))  # noqa: E731
    assert [key(m) for m in got] == [key(m) for m in expected]
    assert Counter(m.arbitration_id for m in got) == Counter(m.arbitration_id for m in expected)
    assert [key(m) for m in got_all] == [key(m) for m in sent]
