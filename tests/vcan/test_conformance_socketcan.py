"""CiA 301 / 402 conformance through the stock ``canopen`` master on real SocketCAN.

The checks of tests/conformance/ (imported, not copied: the same tables and asserts that
run there on the in-host buses) against ONE ``python -m drive_emulator`` process (demo2,
nodes 1 and 2) on ``vcan0`` — every Python start costs 10–20 s in the VM (docs/vcan.md),
so the process serves the whole module. Each check gets a fresh canopen network and node
(no PDO callbacks or subscriptions left over from the one before) after an NMT reset of
every node, which brings the power-on dictionary and 402 state back (the reset check
itself shows it does). One representative set per family:

- PDO/SDO: the valid bit both ways; the COB-ID/mapping changes refused while valid with
  their abort codes, then canopen's remap procedure onto new COB-IDs with transmission
  type 2 — and the 10-byte mapping's frames, seen on a raw SocketCAN socket, are CAN FD
  frames padded with zeros to 12 bytes; segmented and block SDO (0x1008–0x100A, 0x1017).
- NMT/EMCY: heartbeat 0x1017 changes at once, stopped nodes keep beating; reset node
  restores written objects; a fault's EMCY, 0x1001/0x1003/0x603F, and 0x6041 read by SDO
  right after the fault.
- CiA 402: modes, option codes and limits with their aborts; quick stop at rest; CSP
  selected by 0x6060 after canopen remaps RPDO1 to the target position.

The last test ends the process with SIGTERM and reads its report.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import struct
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from hil.core.bus import BusSpec
from tests.conformance.test_conformance_402_canopen import (
    check_402_sdo_writes,
    check_csp_after_rpdo_remap,
    check_quick_stop_at_rest,
)
from tests.conformance.test_conformance_nmt_emcy_canopen import (
    check_fault_emcy_and_error_reset,
    check_heartbeat_follows_1017,
    check_reset_node_restores,
    heartbeats_of,
)
from tests.conformance.test_conformance_pdo_sdo_canopen import (
    check_segmented_sdo,
    check_valid_bit,
    remap_and_check,
)
from tests.integration.test_interop_canopen import (
    WAIT_S,
    canopen_master,
    drive_emulator_process,
    write_run_config,
)

pytestmark = pytest.mark.vcan

SPEC = BusSpec("socketcan", "vcan0")
NODES = (1, 2)  # demo2


@pytest.fixture(scope="module")
def emulator(
    canfd_module: None, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[dict[str, Any]]:
    """The one drive emulator process of this module, up (boot-up seen) on vcan0."""
    if os.environ.get("HIL_VCAN_OUT"):  # keep the drive's log and report after the VM
        out = Path(os.environ["HIL_VCAN_OUT"]) / "conformance"
        out.mkdir(parents=True, exist_ok=True)
    else:
        out = tmp_path_factory.mktemp("conformance")
    eds = write_run_config(SPEC, out)
    with contextlib.ExitStack() as stack:
        with canopen_master(SPEC, eds) as (_network, node):  # only to see the boot-up
            proc, log = stack.enter_context(drive_emulator_process(out))
            node.nmt.wait_for_bootup(WAIT_S)
        yield {"proc": proc, "log": log, "dir": out, "eds": eds}


@pytest.fixture
def drive(emulator: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """A fresh canopen network and node 1 after an NMT reset of every node."""
    proc: subprocess.Popen[bytes] = emulator["proc"]
    if proc.poll() is not None:
        pytest.fail(f"the drive emulator ended ({proc.returncode}):\n{emulator['log'].read_text()}")
    with canopen_master(SPEC, emulator["eds"]) as (network, node):
        beats = [heartbeats_of(network, n) for n in NODES]
        network.nmt.state = "RESET"
        for q in beats:  # the boot-up frame of each node; heartbeats before it pass
            while q.get(timeout=WAIT_S) != b"\x00":
                pass
        yield {**emulator, "node": node, "network": network}


def check_remap_and_fd_frames(drive: dict[str, Any]) -> None:
    """remap_and_check, with the new TPDO's frames also read from a raw SocketCAN socket:
    the 10-byte mapping goes out as CAN FD frames of 12 bytes, the last two zero."""
    raw = can.Bus(
        interface="socketcan",
        channel=SPEC.channel,
        fd=True,
        can_filters=[{"can_id": 0x1A1, "can_mask": 0x7FF, "extended": False}],
    )
    try:
        remap_and_check(drive["node"], drive["network"])
        frames = [raw.recv(WAIT_S) for _ in range(3)]
        extra = raw.recv(0.0)
    finally:
        raw.shutdown()
    assert None not in frames and extra is None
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
    check: Callable[[dict[str, Any]], None], drive: dict[str, Any]
) -> None:
    check(drive)


def test_the_emulator_ends_on_sigterm_with_its_report(emulator: dict[str, Any]) -> None:
    proc: subprocess.Popen[bytes] = emulator["proc"]
    assert proc.poll() is None, emulator["log"].read_text()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(WAIT_S) == 0, emulator["log"].read_text()
    report = json.loads((emulator["dir"] / "drives.json").read_text())
    print(json.dumps({k: v for k, v in report.items() if k != "drives"}))
    assert report["malformed_frames"] == 0
    assert report["sync_losses"] == 0 and report["heartbeat_losses"] == 0
