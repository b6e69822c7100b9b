"""CiA 301 / 402 conformance through the stock ``canopen`` master on real SocketCAN.

The checks of tests/conformance/ (imported, not copied: the same tables and asserts that
run there on the in-host buses) against the session's ONE ``python -m drive_emulator``
(demo2, nodes 1 and 2) on ``vcan0`` (conftest.py ``SharedDrives``: every Python start
costs 10–20 s in the VM, docs/vcan.md; test_interop_canopen_socketcan.py uses the same
process after these, then ends it and judges its report). Each check gets a fresh
canopen network and node after an NMT reset of every node, which brings the power-on
dictionary and 402 state back (the reset check itself shows it does). One
representative set per family:

- PDO/SDO: the valid bit both ways; the COB-ID/mapping changes refused while valid with
  their abort codes, then canopen's remap procedure onto new COB-IDs with transmission
  type 2 — and the 10-byte mapping's frames, seen on a raw SocketCAN socket, are CAN FD
  frames padded with zeros to 12 bytes; segmented and block SDO (0x1008–0x100A, 0x1017).
- NMT/EMCY: heartbeat 0x1017 changes at once, stopped nodes keep beating; reset node
  restores written objects; a fault's EMCY, 0x1001/0x1003/0x603F, and 0x6041 read by SDO
  right after the fault.
- CiA 402: modes, option codes and limits with their aborts; quick stop at rest; CSP
  selected by 0x6060 after canopen remaps RPDO1 to the target position.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import can
import pytest

from tests.conformance.test_conformance_402_canopen import (
    check_402_sdo_writes,
    check_csp_after_rpdo_remap,
    check_quick_stop_at_rest,
)
from tests.conformance.test_conformance_nmt_emcy_canopen import (
    check_fault_emcy_and_error_reset,
    check_heartbeat_follows_1017,
    check_reset_node_restores,
)
from tests.conformance.test_conformance_pdo_sdo_canopen import (
    check_segmented_sdo,
    check_valid_bit,
    remap_and_check,
)
from tests.integration.test_interop_canopen import WAIT_S

pytestmark = pytest.mark.vcan


def check_remap_and_fd_frames(drive: dict[str, Any]) -> None:
    """remap_and_check, with the new TPDO's frames also read from a raw SocketCAN socket:
    the 10-byte mapping goes out as CAN FD frames of 12 bytes, the last two zero."""
    raw = can.Bus(
        interface="socketcan",
        channel="vcan0",
        fd=True,
        can_filters=[{"can_id": 0x1A1, "can_mask": 0x7FF, "extended": False}],
    )
    try:
        remap_and_check(drive["node"], drive["network"])
        got_frames = [raw.recv(WAIT_S) for _ in range(3)]
        extra = raw.recv(0.0)
    finally:
        raw.shutdown()
    frames = [m for m in got_frames if m is not None]
    assert len(frames) == 3 and extra is None
    got = [(m.arbitration_id, m.is_fd, m.dlc, len(m.data), bytes(m.data[10:])) for m in frames]
    assert got == [(0x1A1, True, 12, 12, b"\x00\x00")] * 3
    words = [struct.unpack_from("<H", m.data)[0] & 0x6F for m in frames]
    assert words == [0x40, 0x21, 0x21]  # the statuswords canopen decoded from them


CHECKS: list[Callable[[dict[str, Any]], None]] = [
    check_valid_bit,
    check_remap_and_fd_frames,
    check_segmented_sdo,
    check_heartbeat_follows_1017,
    check_reset_node_restores,
    check_fault_emcy_and_error_reset,
    check_402_sdo_writes,
    check_quick_stop_at_rest,
    check_csp_after_rpdo_remap,
]


@pytest.mark.parametrize("check", CHECKS, ids=[c.__name__.removeprefix("check_") for c in CHECKS])
def test_conformance_on_vcan0(
    check: Callable[[dict[str, Any]], None], demo2: dict[str, Any]
) -> None:
    check(demo2)
