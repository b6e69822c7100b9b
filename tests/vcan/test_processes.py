"""The drive emulator and the controller as two real processes on real SocketCAN.

In the VM every Python start costs 10–20 s, so each run here is shared by several
tests (module-scoped fixtures) and kept short; nothing judges timing. The wall-clock
supervision limits (reply timeout, lockstep watchdog) are raised so that the slow
guest cannot trip them by accident; the SYNC-loss test sets its own.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

from hil.apps.run import RunOutcome, _children_env, resolve_buses
from hil.core.bus import parse_bus_spec, socketcan_available
from hil.core.canlog import FrameLog, read_log
from hil.core.config import LoadStep, RunConfig
from hil.core.reports import load_drives, load_result
from protocols import canopen as co

pytestmark = pytest.mark.vcan

VM = os.environ.get("HIL_VCAN_MODE") == "vm"
WAIT_S = 240.0 if VM else 30.0  # process start-up in the guest is slow; a pass returns early
SLOW_GUEST = {"reply_timeout": 20.0, "lockstep_watchdog": 20.0, "heartbeat_consumer_ms": 0}


@pytest.fixture(scope="module")
def vcan_fd() -> None:
    """vcan0 and vcan1 up with mtu 72, checked once for the module's shared runs (the
    conftest's checks are per test and would come after a module-scoped run)."""
    problems = []
    for ch in ("vcan0", "vcan1"):
        ok, why = socketcan_available(ch)
        mtu = Path(f"/sys/class/net/{ch}/mtu")
        if not ok:
            problems.append(why)
        elif int(mtu.read_text()) != 72:
            problems.append(f"{ch} has mtu {mtu.read_text().strip()}, CAN FD needs 72")
    if not problems:
        return
    if os.environ.get("HIL_VCAN_REQUIRED") == "1":
        pytest.fail(f"HIL_VCAN_REQUIRED=1 but SocketCAN is not usable: {'; '.join(problems)}")
    pytest.skip(f"needs vcan0/vcan1 (mtu 72): {'; '.join(problems)}; run tools/vcan_run.py")


def _out_dir(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """Run folders go to the runner's shared directory when there is one (kept after
    the VM), else to pytest's temporary directory."""
    base = os.environ.get("HIL_VCAN_OUT")
    if base:
        d = Path(base) / name
        d.mkdir(parents=True, exist_ok=True)
        return d
    return tmp_path_factory.mktemp(name)


def _start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", *args], stdout=out, stderr=subprocess.STDOUT, env=_children_env()
        )


def keep_alive_until_master(channels: list[str], ctl: subprocess.Popen[bytes], log: Path) -> None:
    """Send master heartbeats (0x77F, pre-operational) until the controller has opened
    its buses. The drive emulator exits after 30 s without a frame, and in the guest the
    controller's start-up can take longer than that (seen: the drives gave up 10 s
    before the first NMT command arrived)."""
    buses = [can.Bus(interface="socketcan", channel=ch, fd=True) for ch in channels]
    try:
        beat = can.Message(arbitration_id=0x77F, data=b"\x7f", is_extended_id=False)
        while ctl.poll() is None and "Created a socket" not in log.read_text(errors="replace"):
            for b in buses:
                b.send(beat)
            time.sleep(1.0)  # a 1 Hz heartbeat, not a synchronisation
    finally:
        for b in buses:
            b.shutdown()


def run_pair(cfg: RunConfig, d: Path, can_log: Path | None = None) -> RunOutcome:
    """``hil run``'s two processes, but the controller only once the drive emulator is
    ready: ``launch`` starts both at once, and in the guest the drive emulator's start-up
    can outlast the controller's 10 s boot-up wait (seen: "no boot-up from node(s)")."""
    cfg = resolve_buses(cfg)
    (d / "run.json").write_text(cfg.to_json())
    flog = FrameLog([parse_bus_spec(b) for b in cfg.buses], can_log) if can_log else None
    procs: list[subprocess.Popen[bytes]] = []
    try:
        drv = _start(
            ["drive_emulator", "--exit-when-stopped", "--config", str(d / "run.json"),
             "--report", str(d / "drives.json")],
            d / "drive_emulator.log",
        )  # fmt: skip
        procs.append(drv)
        _wait_for_line(d / "drive_emulator.log", ", ready", WAIT_S, drv)
        ctl = _start(
            ["controller_rt", "--config", str(d / "run.json"), "--result", str(d / "result.json"),
             "--samples", str(d / "samples.npz")],
            d / "controller.log",
        )  # fmt: skip
        procs.append(ctl)
        keep_alive_until_master(
            [parse_bus_spec(b).channel for b in cfg.buses], ctl, d / "controller.log"
        )
        ctl.wait(WAIT_S * 2)
        drv.wait(WAIT_S)  # the drives exit once NMT has stopped them all
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        if flog is not None:
            flog.close()

    log = (d / "controller.log").read_text(errors="replace").strip().splitlines()
    return RunOutcome(
        int(ctl.returncode),
        d,
        cfg,
        load_result(d / "result.json"),
        load_drives(d / "drives.json"),
        "\n".join(log[-3:]),
    )


@pytest.fixture(scope="module")
def mistral_run(tmp_path_factory: pytest.TempPathFactory, vcan_fd: None) -> RunOutcome:
    """One short MISTRAL run, 6 drives, 3 on vcan0 and 3 on vcan1, with a frame log:
    bring-up, 30 ms of tracking, then 200 kN down on leg 1 (node 2), far more than
    its motor holds: the leg runs away, node 2 faults on overspeed (EMCY 0x8400, max
    motor speed 0x6080, docs/design.md §1.7) and the controller fault-stops (one pair
    of processes for both, as each Python start costs 10-20 s in the guest)."""
    d = _out_dir(tmp_path_factory, "mistral")
    cfg = RunConfig(
        robot="mistral",
        buses=("socketcan:vcan0", "socketcan:vcan1"),
        duration=0.1,
        record=False,
        load_step=LoadStep(0.03, 1, -2e5),
        **SLOW_GUEST,  # type: ignore[arg-type]
    )
    t0 = time.monotonic()
    out = run_pair(cfg, d, can_log=d / "frames.log")
    (d / "wall_s.txt").write_text(f"{time.monotonic() - t0:.1f}\n")
    return out


def test_mistral_two_buses_bring_up_track_then_fault_stop(
    mistral_run: RunOutcome, canfd: None
) -> None:
    out = mistral_run
    assert out.status == 3, out.message  # fault-stop
    r, d = out.result, out.drives
    assert r is not None and d is not None
    assert out.config.buses == ("socketcan:vcan0", "socketcan:vcan1")
    assert r.enable_cycles == 3  # shutdown, switch on, enable operation: one SYNC each
    trip = r.trip
    # the drive's own overspeed fault comes before the controller's following-error
    # check (5 mm): its EMCY crossed vcan0, and the statusword said FAULT
    assert trip.kind == "drive_fault" and trip.node == 2 and trip.axis == 1
    assert [(e.node, e.code) for e in r.emcy] == [(2, "0x8400")]
    # the step lands at 30 ms of plant time, counted from the first SYNC: the
    # controller's t = 0.03 - its 3 enable cycles; the fault within 10 cycles of it
    step_t = 0.03 - r.enable_cycles * out.config.period
    assert step_t <= trip.t < step_t + 10 * out.config.period
    s = np.load(out.run_dir / "samples.npz")
    sw = s["statusword"]
    assert sw.shape == (r.cycles, 6)
    before = slice(0, 55)  # samples before the load step reaches the measurement
    assert np.all((sw[before] & 0x6F) == 0x27)  # Operation Enabled, every drive, every cycle
    assert np.all(sw[before] & (1 << 12))  # CST: target torque applied
    # tracking until the step: 2.3 µm at most on the host (lockstep: the same here)
    assert np.abs(s["q"][before] - s["q_d"][before]).max() < 5e-6
    syncs = r.enable_cycles + r.cycles + r.stop_cycles
    for node in map(str, range(1, 7)):
        drive = d.drives[node]
        assert drive.syncs == syncs, node
        assert drive.rpdo_length_errors == 0, node
        faulted = node == "2"
        assert drive.state == ("FAULT" if faulted else "SWITCH_ON_DISABLED"), node
        assert drive.emcy == (["0x8400"] if faulted else []), node
        assert drive.nmt == "STOPPED" and drive.brake is True, node
    assert d.plant_events[0].what.startswith("load step -200000 N on axis 1")
    assert d.unknown_frames == 0 and d.malformed_frames == 0
    assert d.sync_losses == 0


def test_mistral_frame_log_has_fd_pdos_per_bus(mistral_run: RunOutcome, canfd: None) -> None:
    out = mistral_run
    r, d = out.result, out.drives
    assert r is not None and d is not None, out.message
    msgs = read_log(out.run_dir / "frames.log")
    counts = Counter((m.channel, m.arbitration_id) for m in msgs)
    syncs = r.enable_cycles + r.cycles + r.stop_cycles
    buses = {"vcan0": (1, 2, 3), "vcan1": (4, 5, 6)}
    for ch, nodes in buses.items():
        assert counts[(ch, co.SYNC_ID)] == syncs, ch
        for n in range(1, 7):
            here = n in nodes
            assert counts[(ch, 0x180 + n)] == (syncs if here else 0), (ch, n)
            assert counts[(ch, 0x200 + n)] == (d.drives[str(n)].rpdos if here else 0)
    tpdos = [m for m in msgs if 0x181 <= m.arbitration_id <= 0x186]
    rpdos = [m for m in msgs if 0x201 <= m.arbitration_id <= 0x206]
    assert len(tpdos) == 6 * syncs
    assert all(m.is_fd and m.bitrate_switch and not m.error_state_indicator for m in tpdos)
    assert all(m.is_fd and m.bitrate_switch for m in rpdos)
    assert {len(m.data) for m in tpdos} == {12} and {len(m.data) for m in rpdos} == {4}
    services = [m for m in msgs if m.arbitration_id in (0x000, 0x080) or m.arbitration_id > 0x580]
    assert services and not any(m.is_fd for m in services)


def _wait_for_line(path: Path, text: str, timeout: float, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path} within {timeout} s:\n{path.read_text()}")
