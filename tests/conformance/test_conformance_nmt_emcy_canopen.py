"""CiA 301 NMT, heartbeat and EMCY conformance through the stock ``canopen`` master.

A real ``python -m drive_emulator`` (demo2, nodes 1 and 2) on python-can's multicast bus,
driven by canopen's ``BaseNode402`` from the EDS our dictionary exports, as in
tests/integration/test_interop_canopen.py. Each case names the abort code or the frame
the drive must produce.
"""

from __future__ import annotations

import queue
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from hil.core.bus import BusSpec
from protocols.drive_od import LOAD_SIGNATURE, SAVE_SIGNATURE
from tests.integration.test_interop_canopen import WAIT_S, canopen_and_drives

NODE = 1


@pytest.fixture
def drive(udp_spec: BusSpec, tmp_path: Path) -> Iterator[dict[str, Any]]:
    with canopen_and_drives(udp_spec, tmp_path) as ctx:
        yield ctx


def frames_on(network: canopen.Network, cob: int) -> queue.Queue[bytes]:
    """Every frame on COB-ID ``cob`` from now on."""
    q: queue.Queue[bytes] = queue.Queue()
    network.subscribe(cob, lambda _id, data, _ts: q.put(bytes(data)))
    return q


def heartbeats_of(network: canopen.Network, node: int) -> queue.Queue[bytes]:
    """Every heartbeat frame of ``node`` from now on."""
    return frames_on(network, 0x700 + node)


def var(node: canopen.BaseNode402, index: int, sub: int) -> Any:
    """The SDO variable index:sub (a plain variable for sub 0 of a VAR)."""
    if isinstance(node.object_dictionary[index], canopen.objectdictionary.ODVariable):
        return node.sdo[index]
    return node.sdo[index][sub]


def logged_emcy(node: canopen.BaseNode402, code: int) -> Any:
    """The first EMCY ``code`` in canopen's log of the node, waiting up to WAIT_S."""
    cond = node.emcy.emcy_received
    with cond:
        assert cond.wait_for(lambda: any(e.code == code for e in node.emcy.log), WAIT_S), (
            f"no EMCY 0x{code:04X}: {[hex(e.code) for e in node.emcy.log]}"
        )
        return next(e for e in node.emcy.log if e.code == code)


def reset(node: canopen.BaseNode402, network: canopen.Network, command: str) -> None:
    """NMT reset node/communication; returns on the boot-up frame (0x700 + id, 0x00)."""
    beats = heartbeats_of(network, node.id)
    node.nmt.state = command
    while beats.get(timeout=WAIT_S) != b"\x00":
        pass


def sync_status(network: canopen.Network, statuses: queue.Queue[int]) -> int:
    """One SYNC; the statusword of the TPDO1 it brings."""
    drain(statuses)
    network.sync.transmit()
    return statuses.get(timeout=WAIT_S)


def enable_by_pdo(node: canopen.BaseNode402, network: canopen.Network) -> queue.Queue[int]:
    """Walk to operation enabled by RPDO controlword + SYNC; TPDO1 statuswords queue."""
    node.setup_402_state_machine(read_pdos=True)  # reads RPDO1/TPDO1 back, subscribes
    statuses: queue.Queue[int] = queue.Queue()
    node.tpdo[1].add_callback(lambda m: statuses.put(m["Statusword"].raw))
    rpdo = node.rpdo[1]
    for cw in (0x06, 0x07, 0x0F):
        rpdo["Controlword"].raw = cw
        rpdo.transmit()
        sync_status(network, statuses)
    return statuses


def drain(q: queue.Queue[Any]) -> list[Any]:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


# (index, sub, value written, the abort code canopen reports; 0 = accepted)
SDO_CASES = [
    (0x1016, 1, (127 << 16) | 1000, 0),
    (0x1016, 2, (127 << 16) | 500, 0x06040043),  # the master is consumed by sub 1 already
    (0x1016, 2, (128 << 16) | 500, 0x06090030),  # node id > 127
    (0x1003, 0, 1, 0x06090030),  # only 0 (clear) may be written
    (0x1003, 0, 0, 0),
    (0x1003, 1, 0, 0x06010002),  # the history itself is read only
    (0x1010, 1, 0x12345678, 0x08000020),  # not the "save" signature
    (0x1011, 1, SAVE_SIGNATURE, 0x08000020),  # not the "load" signature
    (0x1014, 0, 0x000000A1, 0x06090030),  # a new EMCY CAN-ID while it is valid
    (0x1014, 0, 0x80000081, 0),  # invalidate
    (0x1014, 0, 0x00000601, 0x06090030),  # a restricted CAN-ID (SDO requests)
    (0x1014, 0, 0x000000A1, 0),  # the new CAN-ID, valid again
    (0x1015, 0, 10, 0),
]


def test_sdo_writes_to_the_communication_objects(drive: dict[str, Any]) -> None:
    node: canopen.BaseNode402 = drive["node"]
    got = []
    for index, sub, value, _abort in SDO_CASES:
        try:
            var(node, index, sub).raw = value
            got.append(0)
        except SdoAbortedError as exc:
            got.append(exc.code)
    assert got == [c[3] for c in SDO_CASES]
    assert node.sdo[0x1014].raw == 0xA1
    assert node.sdo[0x1010][1].raw == 1 and node.sdo[0x1011][1].raw == 1


def test_stopped_nodes_keep_their_heartbeat_which_follows_1017_at_once(
    drive: dict[str, Any],
) -> None:
    check_heartbeat_follows_1017(drive)
    proc: subprocess.Popen[bytes] = drive["proc"]
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(WAIT_S) == 0


def check_heartbeat_follows_1017(drive: dict[str, Any]) -> None:
    """0x1017 = 0 silences the producer, a new period applies at once; every node
    stopped keeps its heartbeat and the process serves on; every node started again."""
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    proc: subprocess.Popen[bytes] = drive["proc"]
    beats = heartbeats_of(network, NODE)
    node.sdo[0x1017].raw = 0  # 0 disables the producer
    drain(beats)
    # nothing within 10 default periods (100 ms) of the write's answer
    with pytest.raises(queue.Empty):
        beats.get(timeout=1.0)
    node.sdo[0x1017].raw = 20
    assert beats.get(timeout=WAIT_S) == b"\x7f"  # pre-operational, at the new period
    network.nmt.state = "STOPPED"  # every node: the process must not end
    assert node.nmt.wait_for_heartbeat(WAIT_S) == "STOPPED"
    while beats.get(timeout=WAIT_S) != b"\x04":
        pass
    assert proc.poll() is None
    network.nmt.state = "OPERATIONAL"
    while beats.get(timeout=WAIT_S) != b"\x05":
        pass
    assert node.sdo[0x1017].raw == 20


# (index, sub, value written before the reset, the value read after it)
RESET_CASES = [
    (0x1017, 0, 250, 100),
    (0x1016, 1, (127 << 16) | 400, 0),
    (0x1800, 5, 30, 0),  # TPDO1 event timer (type 1 keeps it sending on every SYNC)
    (0x1400, 5, 30, 0),
    (0x605A, 0, 1, 2),
    (0x6007, 0, 3, 1),
]


def test_reset_node_restores_the_dictionary_and_restarts_402(drive: dict[str, Any]) -> None:
    check_reset_node_restores(drive)


def check_reset_node_restores(drive: dict[str, Any]) -> None:
    """The objects of RESET_CASES and 0x6072 written, operation enabled, NMT reset node:
    the power-on values, and switch on disabled even after NMT start and a SYNC."""
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    max_torque = node.sdo[0x6072].raw
    for index, sub, value, _after in RESET_CASES:
        var(node, index, sub).raw = value
    node.sdo[0x6072].raw = max_torque // 2
    # into operation enabled: NMT start, CST, the 402 walk by RPDO controlword + SYNC
    node.nmt.state = "OPERATIONAL"
    node.sdo[0x6060].raw = 10
    statuses = enable_by_pdo(node, network)
    assert node.sdo[0x6041].raw & 0x6F == 0x27
    reset(node, network, "RESET")
    after = [var(node, i, s).raw for i, s, _v, _a in RESET_CASES]
    assert after == [a for _i, _s, _v, a in RESET_CASES]
    assert node.sdo[0x6072].raw == max_torque
    assert node.sdo[0x6060].raw == 0
    assert node.sdo[0x6041].raw & 0x4F == 0x40  # switch on disabled, read at once
    # NMT start alone enables nothing: still switch on disabled at the next SYNC
    node.nmt.state = "OPERATIONAL"
    assert sync_status(network, statuses) & 0x4F == 0x40


def test_store_then_reset_brings_the_stored_values_back_load_the_defaults(
    drive: dict[str, Any],
) -> None:
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    node.sdo[0x1017].raw = 40
    node.sdo[0x1010][1].raw = SAVE_SIGNATURE
    node.sdo[0x1017].raw = 70
    reset(node, network, "RESET")
    assert node.sdo[0x1017].raw == 40
    node.sdo[0x1011][1].raw = LOAD_SIGNATURE
    reset(node, network, "RESET COMMUNICATION")
    assert node.sdo[0x1017].raw == 100


def test_fault_emcy_register_history_and_error_reset(drive: dict[str, Any]) -> None:
    check_fault_emcy_and_error_reset(drive)


def check_fault_emcy_and_error_reset(drive: dict[str, Any]) -> None:
    """A communication fault in operation enabled: EMCY, 0x1001, 0x1003, 0x603F, and a
    statusword read at once that says fault; then the fault reset and its EMCY 0x0000."""
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    node.nmt.state = "OPERATIONAL"
    node.sdo[0x6060].raw = 10
    enable_by_pdo(node, network)
    # leaving OPERATIONAL in operation enabled: abort connection, 0x6007 = 1: fault
    node.nmt.state = "PRE-OPERATIONAL"
    emcy = logged_emcy(node, 0x8100)
    assert emcy.register == 0x11  # generic + communication
    # an SDO read right after the fault, before any SYNC, shows it
    assert node.sdo[0x6041].raw & 0x4F == 0x08
    assert node.sdo[0x1001].raw == 0x11
    assert [node.sdo[0x1003][i].raw for i in (0, 1)] == [1, 0x8100]
    assert node.sdo[0x603F].raw == 0x8100
    assert node.emcy.active and node.emcy.active[-1].code == 0x8100
    node.sdo[0x6040].raw = 0x80  # fault reset (transition 15)
    reset = logged_emcy(node, 0x0000)  # it may come with the SDO answer, before a wait()
    assert reset.register == 0
    assert node.emcy.active == []  # canopen's own view: the error reset cleared it
    assert node.sdo[0x1001].raw == 0
    assert node.sdo[0x1003][0].raw == 1  # the history stays until 0 is written
    node.sdo[0x1003][0].raw = 0
    assert node.sdo[0x1003][0].raw == 0
