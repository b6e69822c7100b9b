"""The stock ``canopen`` master against ``python -m drive_emulator`` on real SocketCAN,
then the drive's SYNC-loss reaction and its kernel receive filters, in the same run.

The session's one drive emulator process (conftest.py ``SharedDrives``, demo2; every
Python start costs 10–20 s in the VM), after test_conformance_socketcan.py's checks and
an NMT reset of every node, serves:
1. the sequence of tests/integration/test_interop_canopen.py (SDO, PDO configuration,
   NMT, CST, CiA 402 to Operation Enabled through canopen's BaseNode402, RPDO torque
   seen in the next SYNC's TPDO) on ``vcan0``: canopen sends classic frames (its RPDO
   too), the drive answers with CAN FD TPDOs, canopen's socket receives both kinds;
2. frames of other nodes (5 and 9: TPDO, RPDO, SDO request, EMCY, heartbeat) put on
   the bus by a third socket, which the drive group would count as unknown had the
   kernel's CAN_RAW_FILTER lists on its sockets let them through;
3. the master going silent while node 1 is in Operation Enabled (SYNC stops, as when
   the master process dies; the host test tests/integration/test_drive_safety.py kills
   the real controller): the SYNC watchdog trips, the drive sends EMCY 0x8100 —
   decoded by canopen's own EMCY consumer and seen by a raw socket — and ends in FAULT
   with the brake on (0x6007 = 1, 0x605E = 0).
Then the process ends on SIGTERM, and its report covers every test that used it: no
unknown or malformed frame, and this test's SYNC loss the only one.
"""

from __future__ import annotations

from typing import Any

import can
import pytest

from protocols import canopen as co
from tests.integration.test_interop_canopen import VM, WAIT_S, exercise_as_canopen_master

pytestmark = pytest.mark.vcan

FOREIGN = (0x189, 0x209, 0x609, 0x089, 0x709, 0x185, 0x205, 0x605)  # nodes 9 and 5


def test_canopen_master_then_sync_loss_on_vcan0(demo2: dict[str, Any], canfd: None) -> None:
    ctx = demo2
    observer = can.Bus(
        interface="socketcan",
        channel="vcan0",
        fd=True,
        can_filters=[{"can_id": co.emcy_id(1), "can_mask": 0x7FF, "extended": False}],
    )
    injector = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    try:
        exercise_as_canopen_master(ctx, finish=False, plain_402=VM)
        for _ in range(20):
            for cob in FOREIGN:
                fd = 0x180 <= cob < 0x580
                injector.send(
                    can.Message(arbitration_id=cob, data=bytes(12 if fd else 8),
                                is_extended_id=False, is_fd=fd, bitrate_switch=fd)
                )  # fmt: skip
        # no more SYNC from here on: the watchdog (conftest.DEMO2_WATCHDOG_S) trips
        emcy = ctx["node"].emcy.wait(0x8100, timeout=WAIT_S)
        raw = observer.recv(WAIT_S)
        report = ctx["drives"].end()  # SIGTERM, exit code 0, drives.json
    finally:
        observer.shutdown()
        injector.shutdown()
    assert emcy is not None, "canopen's EMCY consumer saw no 0x8100"
    assert emcy.code == 0x8100 and emcy.register & co.ErrorRegister.COMMUNICATION
    assert raw is not None and raw.arbitration_id == 0x081 and not raw.is_fd
    assert co.decode_emcy(bytes(raw.data)).code == 0x8100
    assert report["sync_losses"] == 1 and report["heartbeat_losses"] == 0
    d1 = report["drives"]["1"]
    assert d1["state"] == "FAULT" and d1["brake"] is True
    assert d1["emcy"][-1] == "0x8100" and d1["error_code"] == "0x8100"
    assert report["drives"]["2"]["nmt"] == "PRE_OPERATIONAL"  # not started since the reset
    # 160 foreign frames crossed vcan0; the filtered sockets delivered none of them
    # (the shared process also served the conformance checks, which send node 1's RPDO
    # while it is invalid on purpose: such a frame may reach the group before the kernel
    # filter is renewed and counts as unknown, so only the foreign nodes' IDs are judged)
    foreign = {f"0x{cob:03X}" for cob in FOREIGN}  # the report's key format
    assert not foreign & set(report["unknown_ids"]), report["unknown_ids"]
    assert report["malformed_frames"] == 0
    assert "SYNC timeout" in ctx["log"].read_text()
