"""Interoperability: the stock ``canopen`` package (unmodified) as master of our drives.

The drive emulator runs as its own process (``python -m drive_emulator``); the master
is python ``canopen``'s ``BaseNode402`` built from the EDS our object dictionary exports
(``ObjectDictionary.to_eds()``), on a python-can bus from ``hil.core.bus.make_bus``. It reads
and writes objects over SDO (and gets the abort for a refused value), reads the PDO
configuration back from the drive, brings NMT to OPERATIONAL and the CiA 402 state
machine to Operation Enabled through canopen's own state logic, selects CST, and
exchanges PDOs on SYNC: a target torque sent in RPDO1 appears as torque actual in the
TPDO of the next SYNC (docs/design.md §1.4), never in the one before.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from drive_emulator.__main__ import build_group
from hil.apps.run import _children_env
from hil.core.bus import BusSpec, make_bus
from hil.core.config import RunConfig, resolve

NODE = 1
VM = os.environ.get("HIL_VCAN_MODE") == "vm"
WAIT_S = 240.0 if VM else 20.0  # a wait that succeeds returns at once
WATCHDOG_S = 30.0 if VM else 2.0  # the slow guest must not trip the drives' SYNC watchdog


@contextlib.contextmanager
def canopen_and_drives(
    spec: BusSpec, tmp_path: Path, watchdog: float = WATCHDOG_S, by_name: bool = False
) -> Iterator[dict[str, Any]]:
    """A canopen network on ``spec``, with ``python -m drive_emulator`` serving demo2
    (nodes 1 and 2) on it; the EDS of node 1 exported from the same object dictionary
    the emulator builds. (tests/vcan composes the three parts below itself: one process
    on ``socketcan:vcan0`` serves several tests there, each with a fresh master.)

    ``by_name``: canopen opens the bus itself, ``Network().connect(interface=...,
    channel=...)``, through python-can's interface registry (``hil_fast`` specs)."""
    eds = write_run_config(spec, tmp_path, watchdog)
    with (
        canopen_master(spec, eds, by_name) as (network, node),
        drive_emulator_process(tmp_path) as (proc, log),
    ):
        node.nmt.wait_for_bootup(WAIT_S)
        yield {"node": node, "network": network, "proc": proc, "log": log, "dir": tmp_path}


def write_run_config(spec: BusSpec, tmp_path: Path, watchdog: float = WATCHDOG_S) -> Path:
    """``run.json`` (demo2 on ``spec``) for the drive emulator in ``tmp_path``; returns the
    EDS of node 1 written beside it, exported from the dictionary the emulator builds."""
    cfg = resolve(
        RunConfig(robot="demo2", buses=(str(spec),), record=False, lockstep_watchdog=watchdog)
    )
    (tmp_path / "run.json").write_text(cfg.to_json())
    eds = tmp_path / "drive1.eds"
    eds.write_text(build_group(cfg).drives[NODE].od.to_eds())
    return eds


@contextlib.contextmanager
def canopen_master(
    spec: BusSpec, eds: Path, by_name: bool = False
) -> Iterator[tuple[canopen.Network, canopen.BaseNode402]]:
    """A connected canopen network on ``spec`` with node 1 as ``BaseNode402`` from ``eds``
    (canopen's timeouts widened in the VM); disconnected on exit."""
    if by_name:
        network = canopen.Network()
        network.connect(interface=spec.interface, channel=f"{spec.channel}:{spec.port}", fd=True)
    else:
        network = canopen.Network(make_bus(spec))
        network.connect()  # with a bus given: only starts canopen's notifier on it
    try:
        node = canopen.BaseNode402(NODE, str(eds))
        network.add_node(node)
        if VM:  # canopen's timeouts (0.2-0.8 s) are tight for the emulated guest
            node.sdo.RESPONSE_TIMEOUT = 10.0
            node.TIMEOUT_SWITCH_OP_MODE = 20.0
            node.TIMEOUT_SWITCH_STATE_SINGLE = 20.0
            node.TIMEOUT_SWITCH_STATE_FINAL = 60.0
            node.TIMEOUT_CHECK_TPDO = 5.0
        yield network, node
    finally:
        # (no second network.sync.stop(): on SocketCAN the kernel's BCM refuses to
        # delete a cyclic task twice, and canopen's SyncProducer does not forget it)
        network.disconnect()


@contextlib.contextmanager
def drive_emulator_process(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    """``python -m drive_emulator`` on ``tmp_path/run.json`` (report ``drives.json``, output
    in ``drive_emulator.log`` beside it); SIGTERM (then kill) on exit if still running."""
    log = tmp_path / "drive_emulator.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "drive_emulator", "--config", str(tmp_path / "run.json"),
             "--report", str(tmp_path / "drives.json")],
            stdout=out, stderr=subprocess.STDOUT, env=_children_env(),
        )  # fmt: skip
        try:
            yield proc, log
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


@pytest.fixture(params=["udp_multicast", "hil_fast", "hil_fast by name"])
def drive_process(
    request: pytest.FixtureRequest, udp_spec: BusSpec, tmp_path: Path
) -> Iterator[dict[str, Any]]:
    """The drive emulator and a canopen master on python-can's msgpack multicast, on
    hil_fast built by make_bus, and on hil_fast opened by canopen through python-can's
    registry (needs the installed metadata: pip install -e . renews it)."""
    kind: str = request.param
    by_name = kind.endswith("by name")
    if by_name and "hil_fast" not in can.VALID_INTERFACES:
        pytest.skip("hil_fast not in the installed metadata (pip install -e . renews it)")
    spec = replace(udp_spec, interface=kind.split()[0])
    with canopen_and_drives(spec, tmp_path, by_name=by_name) as ctx:
        yield ctx


def test_canopen_master_sdo_402_cst_and_pdo_exchange(drive_process: dict[str, Any]) -> None:
    exercise_as_canopen_master(drive_process)


def exercise_as_canopen_master(
    drive_process: dict[str, Any], finish: bool = True, plain_402: bool = False
) -> None:
    """The whole master sequence against the drive emulator; asserts as it goes.

    ``finish=False`` returns after the PDO exchange with node 1 still in Operation
    Enabled and no SYNC running (tests/vcan then lets the SYNC watchdog trip).
    ``plain_402`` walks the 402 state machine with explicit RPDO controlwords and one
    SYNC per step instead of BaseNode402's state setter (which needs canopen's
    periodic RPDO/SYNC tasks and its sub-second timeouts)."""
    node: canopen.BaseNode402 = drive_process["node"]
    network: canopen.Network = drive_process["network"]
    od = node.object_dictionary

    def eds_default(index: int) -> Any:
        var = od[index]
        assert isinstance(var, canopen.objectdictionary.ODVariable)
        return var.default

    # --- SDO: reads against the EDS, writes, and a refused value --------------------
    assert node.sdo[0x1000].raw == 0x00020192 == eds_default(0x1000)
    assert node.sdo[0x1018][4].raw == NODE  # identity: serial number
    rated = node.sdo[0x6076].raw
    assert rated == eds_default(0x6076)
    assert rated > 0
    assert node.sdo[0x6502].raw & (1 << 9)  # CST supported
    node.sdo[0x1017].raw = 250
    assert node.sdo[0x1017].raw == 250
    with pytest.raises(SdoAbortedError) as refused:
        node.sdo[0x6060].raw = 7  # interpolated position: not in 0x6502 (CSP, CSV, CST)
    assert refused.value.code == 0x06090030  # value range exceeded
    with pytest.raises(SdoAbortedError) as missing:
        node.sdo.upload(0x2345, 0)
    assert missing.value.code == 0x06020000  # object does not exist

    # --- PDO configuration read back from the drive over SDO ------------------------
    node.setup_402_state_machine(read_pdos=True)
    tpdo, rpdo = node.tpdo[1], node.rpdo[1]
    assert tpdo.cob_id == 0x180 + NODE and tpdo.trans_type == 1
    assert [v.name for v in tpdo.map] == [
        "Statusword",
        "Position actual value",
        "Velocity actual value",
        "Torque actual value",
    ]
    assert tpdo.length == 96  # bits: 12 bytes, a CAN FD frame
    assert rpdo.cob_id == 0x200 + NODE
    assert [v.name for v in rpdo.map] == ["Controlword", "Target torque"]

    # --- NMT, CST, and the 402 state machine driven by canopen's BaseNode402 --------
    node.nmt.state = "OPERATIONAL"
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"  # SDO write 0x6060, waits for 0x6061
    assert node.sdo[0x6061].raw == 10
    received: queue.Queue[tuple[int, int]] = queue.Queue()
    tpdo.add_callback(lambda m: received.put((m["Statusword"].raw, m["Torque actual value"].raw)))
    rpdo["Target torque"].raw = 0

    def cycle() -> tuple[int, int]:
        """One SYNC and the TPDO it brings (statusword, torque actual)."""
        network.sync.transmit()
        try:
            return received.get(timeout=WAIT_S)
        except queue.Empty:
            log = drive_process["log"].read_text(errors="replace")
            raise AssertionError(f"no TPDO{NODE} within {WAIT_S} s of a SYNC:\n{log}") from None

    if plain_402:
        # the same transitions by hand: controlword in RPDO1, one SYNC, the TPDO's state
        for cw, mask, value in ((0x06, 0x6F, 0x21), (0x07, 0x6F, 0x23), (0x0F, 0x6F, 0x27)):
            rpdo["Controlword"].raw = cw
            rpdo.transmit()
            status, _ = cycle()
            assert status & mask == value, (hex(cw), hex(status))
    else:
        # RPDO1 is synchronous (type 1), so BaseNode402 leaves sending it to periodic
        # transmission; canopen's own SYNC producer paces the drive meanwhile
        rpdo.start(0.01)
        network.sync.start(0.01)
        node.state = "OPERATION ENABLED"  # shutdown, switch on, enable operation
        network.sync.stop()
        rpdo.stop()
        assert node.state == "OPERATION ENABLED"
    assert node.sdo[0x6041].raw & 0x6F == 0x27

    # --- PDO exchange on SYNC, one frame at a time ----------------------------------
    while not received.empty():
        received.get_nowait()
    status, torque = cycle()
    assert status & 0x6F == 0x27 and torque == 0
    for target in (150, -275, 40):
        rpdo["Target torque"].raw = target
        rpdo.transmit()
        status, torque = cycle()  # the TPDO of the SYNC after the RPDO carries it
        assert torque == target, (target, torque)
        assert status & 0x6F == 0x27 and status & (1 << 12)  # CST: torque applied
    status, torque = cycle()  # no new RPDO: the drive holds the latched command
    assert torque == 40
    if not finish:
        return

    # --- and back down: disable voltage, then NMT stop: the nodes stay alive ---------
    rpdo.start(0.01)
    network.sync.start(0.01)
    node.state = "SWITCH ON DISABLED"
    network.sync.stop()
    rpdo.stop()
    node.nmt.state = "STOPPED"
    proc: subprocess.Popen[bytes] = drive_process["proc"]
    node2 = network.add_node(2)  # the other drive of demo2 was never started
    node2.nmt.state = "STOPPED"
    # a stopped node keeps producing heartbeats (CiA 301) and the process keeps serving
    assert node.nmt.wait_for_heartbeat(WAIT_S) == "STOPPED"
    assert node2.nmt.wait_for_heartbeat(WAIT_S) == "STOPPED"
    assert proc.poll() is None
    node.nmt.state = "PRE-OPERATIONAL"  # and it obeys NMT
    assert node.nmt.wait_for_heartbeat(WAIT_S) == "PRE-OPERATIONAL"
    assert node.sdo[0x1000].raw == 0x00020192
    # the process ends on a signal, with its report
    proc.send_signal(signal.SIGTERM)
    proc.wait(WAIT_S)
    assert proc.returncode == 0, drive_process["log"].read_text()
