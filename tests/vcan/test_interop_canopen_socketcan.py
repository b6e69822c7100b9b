"""The stock ``canopen`` master against ``python -m drive_emulator`` on real SocketCAN.

The same sequence as tests/integration/test_interop_canopen.py (SDO, PDO configuration,
NMT, CST, CiA 402 to Operation Enabled through canopen's BaseNode402, RPDO torque seen
in the next SYNC's TPDO), on ``vcan0`` with the drive emulator's kernel filters in
place: canopen sends classic frames (its RPDO too), the drives answer with CAN FD
TPDOs, and canopen's python-can socket receives both kinds.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bus import BusSpec
from tests.integration.test_interop_canopen import canopen_and_drives, exercise_as_canopen_master

pytestmark = pytest.mark.vcan


def test_canopen_master_on_vcan0(tmp_path: Path, canfd: None) -> None:
    with canopen_and_drives(BusSpec("socketcan", "vcan0"), tmp_path) as ctx:
        exercise_as_canopen_master(ctx)
