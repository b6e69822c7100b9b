"""The pytest plugin (hil.apps.pytest_plugin) used as a user would: a test file outside
the package, run by pytester in its own pytest process, whose CANopen master is the
stock ``canopen`` package driving our emulated drives, and which then asserts on the
recording the fixture hands it."""

from __future__ import annotations

import importlib.metadata
import json
import os
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[2]

USER_TEST = """
import queue

import canopen
from mcap.reader import make_reader


def test_my_master_against_the_drives(hil_drives):
    network = canopen.Network(hil_drives.open_bus())
    network.connect()  # the bus is given: this only starts canopen's notifier
    node = canopen.BaseNode402(1, str(hil_drives.eds[1]))
    network.add_node(node)
    assert node.sdo[0x1000].raw == 0x00020192  # device type: CiA 402 drive
    node.tpdo.read()
    node.rpdo.read()
    node.nmt.state = "OPERATIONAL"
    node.sdo[0x6060].raw = 10  # cyclic synchronous torque
    got = queue.Queue()
    node.tpdo[1].add_callback(lambda m: got.put(m["Statusword"].raw))
    for controlword, state in ((0x06, 0x21), (0x07, 0x23), (0x0F, 0x27)):
        node.rpdo[1]["Controlword"].raw = controlword
        node.rpdo[1].transmit()
        network.sync.transmit()
        assert got.get(timeout=20) & 0x6F == state
    network.disconnect()
    recording = hil_drives.stop()
    with open(recording, "rb") as f:
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert "/drive/1" in topics
    assert hil_drives.drives.drives["1"].state == "OPERATION_ENABLED"
    print("NODES", hil_drives.node_ids, "BUS", hil_drives.bus_kwargs()["interface"])


def test_failing_test_still_stops_the_drives(hil_drives):
    open("pid.txt", "w").write(str(hil_drives.process.pid))
    raise AssertionError("on purpose")
"""


def _plugin_args() -> list[str]:
    """The plugin comes through its pytest11 entry point once the project is installed
    (pip install -e . renews the metadata); from a checkout older than that, by name."""
    names = {ep.name for ep in importlib.metadata.entry_points(group="pytest11")}
    return [] if "hil" in names else ["-p", "hil.apps.pytest_plugin"]


def test_plugin_drives_a_canopen_master_and_records(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    pytester.makepyfile(test_user=USER_TEST)
    res = pytester.runpytest_subprocess(*_plugin_args(), "-s", "-p", "no:cacheprovider")
    res.assert_outcomes(passed=1, failed=1)
    res.stdout.fnmatch_lines(["*NODES (1, 2) BUS *", "*AssertionError: on purpose*"])
    pid = int((pytester.path / "pid.txt").read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # the failing test's drive emulator was stopped (and reaped)
    # each test's run folder has its drive report: the emulator ended through the fixture
    reports = sorted(pytester.path.rglob("hil-0/drives.json"))
    assert reports, "no drive report written"
    assert all(json.loads(p.read_text())["drives"] for p in reports)
