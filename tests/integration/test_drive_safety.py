"""The drives protect themselves: killing the controller mid-run leaves them safe."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from hil.apps.run import _children_env, resolve_buses
from hil.core.bus import BusSpec
from hil.core.config import RunConfig


def wait_for_line(path: Path, text: str, timeout: float) -> str:
    """Poll a log file until a line contains ``text`` (a condition, with a deadline)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            for line in path.read_text(errors="replace").splitlines():
                if text in line:
                    return line
        time.sleep(0.02)
    raise AssertionError(
        f"{text!r} not in {path} within {timeout} s:\n{path.read_text() if path.exists() else ''}"
    )


def test_killing_the_controller_leaves_every_drive_safe(udp_spec: BusSpec, tmp_path: Path) -> None:
    cfg = resolve_buses(
        RunConfig(
            robot="demo2",
            buses=(str(udp_spec),),
            duration=60.0,
            heartbeat_consumer_ms=300,
            lockstep_watchdog=0.5,
        )
    )
    (tmp_path / "run.json").write_text(cfg.to_json())
    env = _children_env()
    drv_log, ctl_log = tmp_path / "drv.log", tmp_path / "ctl.log"
    with open(drv_log, "wb") as dl, open(ctl_log, "wb") as cl:
        drv = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "drive_emulator",
                "--config",
                str(tmp_path / "run.json"),
                "--report",
                str(tmp_path / "drives.json"),
            ],
            stdout=dl,
            stderr=subprocess.STDOUT,
            env=env,
        )
        ctl = subprocess.Popen(
            [sys.executable, "-m", "controller_rt", "--config", str(tmp_path / "run.json")],
            stdout=cl,
            stderr=subprocess.STDOUT,
            env=env,
        )
        try:
            wait_for_line(ctl_log, "cyclic loop started", 30.0)
            os.kill(ctl.pid, signal.SIGKILL)
            ctl.wait(10)
            t_kill = time.monotonic()
            line = wait_for_line(drv_log, "SYNC timeout", 10.0)
            reacted = time.monotonic() - t_kill
            drv.send_signal(signal.SIGTERM)
            assert drv.wait(10) == 0
        finally:
            for p in (ctl, drv):
                if p.poll() is None:
                    p.kill()
    report = json.loads((tmp_path / "drives.json").read_text())
    assert "no SYNC" in line
    assert reacted < 5.0  # detected by the watchdog (0.5 s) and the heartbeat (0.3 s)
    for node, d in report["drives"].items():
        assert d["state"] == "FAULT", node  # 0x6007 = 1: fault, 0x605E = 0: torque off
        assert d["brake"] is True, node
        codes = set(d["emcy"])
        assert codes & {"0x8130", "0x8100"}, (node, codes)  # heartbeat loss or SYNC timeout
    assert report["sync_losses"] >= 1
