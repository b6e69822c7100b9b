"""CiA 402 beyond CST through the stock ``canopen`` master (docs/design.md §1.3, §1.7).

The same real ``python -m drive_emulator`` (demo2) and EDS as
tests/conformance/test_conformance_nmt_emcy_canopen.py: the objects and their aborts, the
EDS as canopen imports it, RPDO1 remapped to the target position by canopen's own PDO
save (the CiA 301 procedure), CSP tracking by PDO, the mode change on the fly, and the
quick stop at rest without torque chatter.
"""

from __future__ import annotations

import queue
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from hil.core.bus import BusSpec
from tests.conformance.test_conformance_nmt_emcy_canopen import drain, var
from tests.integration.test_interop_canopen import WAIT_S, canopen_and_drives

NODE = 1


@pytest.fixture
def drive(udp_spec: BusSpec, tmp_path: Path) -> Iterator[dict[str, Any]]:
    with canopen_and_drives(udp_spec, tmp_path) as ctx:
        yield ctx


# (index, sub, value written, the abort code canopen reports; 0 = accepted)
SDO_CASES = [
    (0x6060, 0, 8, 0),  # CSP
    (0x6060, 0, 9, 0),  # CSV
    (0x6060, 0, 7, 0x06090030),  # interpolated position: not in 0x6502
    (0x6060, 0, 1, 0x06090030),  # profile position: not in 0x6502
    (0x6060, 0, 10, 0),  # CST
    (0x605A, 0, 8, 0),  # quick stop, voltage limit, stay in Quick Stop Active
    (0x605A, 0, 9, 0x06090031),
    (0x605B, 0, 1, 0),  # shutdown: slow down, then Ready To Switch On
    (0x605B, 0, 2, 0x06090031),
    (0x605C, 0, 0, 0),  # disable operation: at once
    (0x605D, 0, 0, 0x06090032),  # halt option 0 is not defined
    (0x605D, 0, 4, 0),
    (0x605E, 0, 4, 0),  # fault reaction: voltage limit
    (0x605E, 0, 5, 0x06090031),
    (0x6074, 0, 1, 0x06010002),  # torque demand: read only
    (0x6080, 0, 0, 0x06090032),  # max motor speed 0
    (0x6087, 0, 50_000, 0),  # torque slope, ‰/s
    (0x6065, 0, 100_000, 0),  # following error window, increments
    (0x6066, 0, 20, 0),  # following error time out, ms
    (0x2010, 4, 2001, 0x06090031),  # velocity feedforward above 200 %
    (0x6502, 0, 0, 0x06010002),  # supported drive modes: read only
]


def test_sdo_writes_to_the_402_objects(drive: dict[str, Any]) -> None:
    check_402_sdo_writes(drive)


def check_402_sdo_writes(drive: dict[str, Any]) -> None:
    """SDO_CASES: modes, option codes, limits and read-only objects, with their aborts."""
    node: canopen.BaseNode402 = drive["node"]
    got = []
    for index, sub, value, _abort in SDO_CASES:
        try:
            var(node, index, sub).raw = value
            got.append(0)
        except SdoAbortedError as exc:
            got.append(exc.code)
    assert got == [c[3] for c in SDO_CASES]
    assert node.sdo[0x6502].raw == 0x380  # bits 7, 8, 9: CSP, CSV, CST


def test_eds_describes_the_402_objects(drive: dict[str, Any]) -> None:
    od = drive["node"].object_dictionary
    expect = {
        0x605B: "Shutdown option code",
        0x605C: "Disable operation option code",
        0x605D: "Halt option code",
        0x6074: "Torque demand",
        0x6080: "Max motor speed",
        0x6087: "Torque slope",
        0x607A: "Target position",
        0x60FF: "Target velocity",
        0x60B1: "Velocity offset",
        0x6065: "Following error window",
        0x2010: "Cascade gains",
    }
    assert {i: od[i].name for i in expect} == expect
    assert od[0x6502].default == 0x380
    assert od[0x607A].pdo_mappable and od[0x60FF].pdo_mappable
    assert not od[0x6074].writable
    assert od[0x605A].max == 8 and od[0x605E].max == 4


def tpdo_queue(node: canopen.BaseNode402) -> queue.Queue[tuple[int, int, int]]:
    """(statusword, position, torque actual) of every TPDO1 from now on."""
    q: queue.Queue[tuple[int, int, int]] = queue.Queue()
    node.tpdo[1].add_callback(
        lambda m: q.put(
            (
                m["Statusword"].raw,
                m["Position actual value"].raw,
                m["Torque actual value"].raw,
            )
        )
    )
    return q


def sync(network: canopen.Network, q: queue.Queue[tuple[int, int, int]]) -> tuple[int, int, int]:
    drain(q)
    network.sync.transmit()
    return q.get(timeout=WAIT_S)


def test_csp_by_pdo_after_canopen_remaps_rpdo1_to_the_target_position(
    drive: dict[str, Any],
) -> None:
    check_csp_after_rpdo_remap(drive)


def check_csp_after_rpdo_remap(drive: dict[str, Any]) -> None:
    """canopen remaps RPDO1 to controlword + target position, 0x6060 := CSP, then a
    1 mm move by PDO settles without following error."""
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    node.tpdo.read()
    node.rpdo.read()
    rpdo = node.rpdo[1]
    rpdo.clear()
    rpdo.add_variable(0x6040)
    rpdo.add_variable(0x607A)
    rpdo.trans_type = 1
    rpdo.enabled = True
    rpdo.save()  # canopen: invalidate, sub 0 := 0, entries, sub 0 := 2, validate
    assert node.sdo[0x1600][0].raw == 2
    assert node.sdo[0x1600][2].raw == 0x607A0020
    node.sdo[0x6060].raw = 8
    assert node.sdo[0x6061].raw == 8  # not producing torque: at once
    node.nmt.state = "OPERATIONAL"
    statuses = tpdo_queue(node)
    _sw, p0, _tq = sync(network, statuses)
    for cw in (0x06, 0x07, 0x0F):
        rpdo["Controlword"].raw = cw
        rpdo["Target position"].raw = p0
        rpdo.transmit()
        sw, _p, _tq = sync(network, statuses)
    assert sw & 0x6F == 0x27 and sw & (1 << 12)  # operation enabled, target followed
    target = p0 + 100_000  # about 1 mm on demo2's x axis, in 20 steps
    for k in range(1, 201):
        rpdo["Target position"].raw = p0 + min(k, 20) * 5_000
        rpdo.transmit()
        sw, p, _tq = sync(network, statuses)
    assert abs(p - target) < 500  # settled within 500 increments (5 µm)
    assert not sw & (1 << 13)  # no following error
    assert node.sdo[0x60F4].raw == pytest.approx(target - p, abs=50)


def enable_cst(node: canopen.BaseNode402, network: canopen.Network) -> queue.Queue[Any]:
    node.tpdo.read()
    node.rpdo.read()
    node.sdo[0x6060].raw = 10
    node.nmt.state = "OPERATIONAL"
    q = tpdo_queue(node)
    rpdo = node.rpdo[1]
    for cw in (0x06, 0x07, 0x0F):
        rpdo["Controlword"].raw = cw
        rpdo["Target torque"].raw = 0
        rpdo.transmit()
        sw, _p, _tq = sync(network, q)
    assert sw & 0x6F == 0x27
    return q


def test_mode_changes_on_the_fly_and_0x6061_follows_at_the_next_sync(
    drive: dict[str, Any],
) -> None:
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    q = enable_cst(node, network)
    node.sdo[0x6060].raw = 9  # CSV, in Operation Enabled
    assert node.sdo[0x6061].raw == 10
    node.rpdo[1].transmit()
    sw, _p, _tq = sync(network, q)
    assert node.sdo[0x6061].raw == 9
    assert sw & 0x6F == 0x27


def test_quick_stop_at_rest_brings_no_torque_chatter(drive: dict[str, Any]) -> None:
    check_quick_stop_at_rest(drive)


def check_quick_stop_at_rest(drive: dict[str, Any]) -> None:
    """Quick stop option 6 in CST at rest: Quick Stop Active with target reached, and
    the torque stays within a tenth of 0x6072 over 40 SYNCs."""
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    node.sdo[0x605A].raw = 6  # ramp, then stay in Quick Stop Active (holding)
    q = enable_cst(node, network)
    rpdo = node.rpdo[1]
    rpdo["Controlword"].raw = 0x02
    torques = []
    for _ in range(40):
        rpdo.transmit()
        sw, _p, tq = sync(network, q)
        torques.append(tq)
    limit = node.sdo[0x6072].raw
    assert sw & 0x6F == 0x07 and sw & (1 << 10)  # quick stop active, target reached
    assert max(abs(t) for t in torques) < limit // 10
