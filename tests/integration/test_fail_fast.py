"""Bad input is refused in the parent before any process starts: exit 2 within seconds,
the message naming the field, no run folder, no child log, no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# generous (a child run takes a minute on a loaded machine; the parent alone a second or
# two, ~10 s at load 20 on 2 cores): the point is that no child process is started
BOUND_S = 30.0

CASES = [
    (["run", "--controller", "bogus"], "controller = 'bogus'"),
    (["run", "--scenario", "bogus"], "scenario = 'bogus'"),
    (["run", "--robot", "foehn", "--scenario", "payload_184"], "scenario = 'payload_184'"),
    (["run", "--robot", "foehn", "--controller", "afbsmc,ffmrac"], "controller = 'afbsmc,ffmrac'"),
    (["run", "--robot", "demo2", "--controller", "afbsmc"], "controller = 'afbsmc'"),
    (["run", "--robot", "nothere"], "robot = 'nothere'"),
    (["run", "--bus", "nosuchinterface:x"], "interface = 'nosuchinterface'"),
    (["run", "--set", "nope=1"], "nope = '1'"),
    (["run", "--set", "duration=abc"], "duration = 'abc'"),
    (["run", "--set", "rate_hz=3"], "rate_hz = 3.0"),
    (["run", "--set", "telemetry_batch=0"], "telemetry_batch = 0"),
    (["run", "--set", "faults=/nonexistent/faults.toml"], "faults = '/nonexistent/faults.toml'"),
    (["study", "--controller", "afbsmc,bogus"], "--controller = 'bogus'"),
    (["study", "--robot", "demo2"], "--robot = 'demo2'"),
    (["study", "--robot", "mistral", "--scenario", "helicoid_1_3hz"], "--scenario"),
    (["study", "--workers", "0"], "--workers = 0"),
    (["faults", "run", "--controller", "bogus"], "controller = 'bogus'"),
    (
        ["faults", "run", "--bus", "x"] if False else ["faults", "run", "--set", "buses=nosuch:x"],
        "interface = 'nosuch'",
    ),
    (["lpe", "--lambda-t", "0.5,abc"], "--lambda-t = '0.5,abc'"),
    (["lpe", "--workers", "0"], "--workers = 0"),
    (["bench", "rt", "--controllers", "afbsmc,bogus"], "controller = 'bogus'"),
    (["bench", "rt", "--robot", "nothere"], "robot = 'nothere'"),
]
if not Path("/sys/class/net/vcan0").exists():
    CASES.append((["run", "--bus", "socketcan:vcan0"], "channel = 'vcan0'"))


def hil(args: list[str], cwd: Path) -> tuple[subprocess.CompletedProcess[str], float]:
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "hil.apps.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return r, time.monotonic() - t0


@pytest.mark.parametrize(("args", "names"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_refused_in_the_parent(args: list[str], names: str, tmp_path: Path) -> None:
    r, took = hil(args, tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert names in r.stderr, r.stderr
    assert "expected" in r.stderr  # what is allowed follows
    assert "Traceback" not in r.stderr
    assert took < BOUND_S, f"{took:.1f} s: the parent should answer before starting anything"
    assert not list(tmp_path.rglob("*.log")), "a child process was started"
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_version(tmp_path: Path) -> None:
    from hil.apps.cli import version

    r, _ = hil(["--version"], tmp_path)
    assert r.returncode == 0
    assert r.stdout.strip() == f"hil {version()}"
    assert version().count(".") >= 2  # 0.1.0
