"""The stock ``canopen`` master against ``python -m drive_emulator`` on real SocketCAN,
then the drive's SYNC-loss reaction and its kernel receive filters, in the same run.

One drive emulator process (every Python start costs 10–20 s in the VM) serves:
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
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import can
import pytest

from hil.core.bus import BusSpec
from protocols import canopen as co
from tests.integration.test_interop_canopen import (
    VM,
    WAIT_S,
    canopen_and_drives,
    exercise_as_canopen_master,
)

pytestmark = pytest.mark.vcan

FOREIGN = (0x189, 0x209, 0x609, 0x089, 0x709, 0x185, 0x205, 0x605)  # nodes 9 and 5
WATCHDOG_S = 5.0 if VM else 1.0  # lockstep SYNC watchdog (wall time), longer than any gap


def test_canopen_master_then_sync_loss_on_vcan0(tmp_path: Path, canfd: None) -> None:
    if os.environ.get("HIL_VCAN_OUT"):  # keep the drive's log and report after the VM
        tmp_path = Path(os.environ["HIL_VCAN_OUT"]) / "canopen"
        tmp_path.mkdir(parents=True, exist_ok=True)
    observer = can.Bus(
        interface="socketcan",
        channel="vcan0",
        fd=True,
        can_filters=[{"can_id": co.emcy_id(1), "can_mask": 0x7FF, "extended": False}],
    )
    injector = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    try:
        with canopen_and_drives(BusSpec("socketcan", "vcan0"), tmp_path, WATCHDOG_S) as ctx:
            exercise_as_canopen_master(ctx, finish=False, plain_402=VM)
            for _ in range(20):
                for cob in FOREIGN:
                    fd = 0x180 <= cob < 0x580
                    injector.send(
                        can.Message(arbitration_id=cob, data=bytes(12 if fd else 8),
                                    is_extended_id=False, is_fd=fd, bitrate_switch=fd)
                    )  # fmt: skip
            # no more SYNC from here on
            emcy = ctx["node"].emcy.wait(0x8100, timeout=WAIT_S)
            raw = observer.recv(WAIT_S)
            proc: subprocess.Popen[bytes] = ctx["proc"]
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(WAIT_S) == 0
    finally:
        observer.shutdown()
        injector.shutdown()
    assert emcy is not None, "canopen's EMCY consumer saw no 0x8100"
    assert emcy.code == 0x8100 and emcy.register & co.ErrorRegister.COMMUNICATION
    assert raw is not None and raw.arbitration_id == 0x081 and not raw.is_fd
    assert co.decode_emcy(bytes(raw.data)).code == 0x8100
    report = json.loads((tmp_path / "drives.json").read_text())
    assert report["sync_losses"] == 1 and report["heartbeat_losses"] == 0
    d1 = report["drives"]["1"]
    assert d1["state"] == "FAULT" and d1["brake"] is True
    assert d1["emcy"][0] == "0x8100" and d1["error_code"] == "0x8100"
    assert report["drives"]["2"]["nmt"] == "PRE_OPERATIONAL"  # never started: untouched
    # 160 foreign frames crossed vcan0; the filtered sockets delivered none of them
    assert report["unknown_frames"] == 0, report["unknown_ids"]
    assert report["malformed_frames"] == 0
    assert "SYNC timeout" in ctx["log"].read_text()
