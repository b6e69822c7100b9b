"""A rig across hosts, on one machine: network namespaces joined by veth pairs.

Three namespaces stand for three machines (controller 10.200.0.1, drives 10.200.0.2,
recorder 10.200.0.3, each with its own loopback), joined by a bridge in a fourth. The
addresses exist only inside them. The controller, the drive emulator and the recorder
run as separate processes, one per namespace, on a ``udp_multicast`` bus bound to the
namespaces' interface (``iface=hil0``) and Zenoh over TCP to the recorder's address; a
real ``dask scheduler`` and two ``dask worker`` s in the namespaces run a small study.
Every namespace and process made here goes on teardown, also when a check fails.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.apps.run import launch, resolve_buses
from hil.apps.study import run_matrix
from hil.core import config as hcfg

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
HOSTS = {"ctl": "10.200.0.1", "drv": "10.200.0.2", "rec": "10.200.0.3"}
PREFIX = 24


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=30)


def _why_no_namespaces() -> str:
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"hilprobe{uuid.uuid4().hex[:6]}"
    try:
        _sh("ip", "netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        return f"cannot create a network namespace: {err.decode().strip() or exc}"
    _sh("ip", "netns", "del", probe)
    return ""


class Rig:
    """The namespaces and processes of one test run (unique names; all removed by close)."""

    def __init__(self) -> None:
        self.tag = uuid.uuid4().hex[:6]
        self.ns = {role: f"hil{role}{self.tag}" for role in HOSTS}
        self.bridge = f"hilbr{self.tag}"
        self.made: list[str] = []
        self.procs: list[subprocess.Popen[bytes]] = []
        self.env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")

    def build(self) -> None:
        _sh("ip", "netns", "add", self.bridge)
        self.made.append(self.bridge)
        _sh("ip", "-n", self.bridge, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        _sh("ip", "-n", self.bridge, "link", "set", "br0", "up")
        for role, addr in HOSTS.items():
            ns = self.ns[role]
            _sh("ip", "netns", "add", ns)
            self.made.append(ns)
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
            peer = f"p{role}"
            _sh(
                "ip", "link", "add", "hil0", "netns", ns, "type", "veth",
                "peer", "name", peer, "netns", self.bridge,
            )  # fmt: skip
            _sh("ip", "-n", self.bridge, "link", "set", peer, "master", "br0", "up")
            _sh("ip", "-n", ns, "addr", "add", f"{addr}/{PREFIX}", "dev", "hil0")
            _sh("ip", "-n", ns, "link", "set", "hil0", "up")
            _sh("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", "hil0")

    def start(self, role: str, *cmd: str, log: Path) -> subprocess.Popen[bytes]:
        f = open(log, "wb")  # noqa: SIM115 - the process owns it; closed with the test
        p = subprocess.Popen(
            ["ip", "netns", "exec", self.ns[role], *cmd],
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=self.env,
        )
        f.close()
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for ns in self.made:  # anything left in our namespaces was started by this test
            pids = subprocess.run(
                ["ip", "netns", "pids", ns], capture_output=True, text=True
            ).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), 9)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def rig() -> Iterator[Rig]:
    why = _why_no_namespaces()
    if why:
        pytest.skip(why)
    r = Rig()
    try:
        r.build()
        yield r
    finally:
        r.close()
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert r.tag not in left, f"namespaces left behind: {left}"


def _wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout} s")
        time.sleep(0.05)  # polling a condition with a deadline, not synchronising by time


def _samples(mcap: Path) -> dict[str, tuple[int, str]]:
    """(count, sha256 of the payloads) of the /controller, /drive/N and /truth samples."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out: dict[str, tuple[int, Any]] = {}
    with open(mcap, "rb") as f:
        for r in StreamReader(f).records:
            if isinstance(r, Channel):
                topics[r.id] = r.topic
            elif isinstance(r, Message):
                t = topics[r.channel_id]
                if t in ("/controller", "/truth") or t.startswith("/drive/"):
                    n, h = out.get(t, (0, hashlib.sha256()))
                    h.update(r.data)
                    out[t] = (n + 1, h)
    return {t: (n, h.hexdigest()) for t, (n, h) in out.items()}


def test_a_lockstep_run_across_three_namespaces_equals_loopback(rig: Rig, tmp_path: Path) -> None:
    run_id = f"mh{rig.tag}"
    endpoint = f"tcp/{HOSTS['rec']}:7447"
    cfg = hcfg.from_mapping(
        {
            "robot": "mistral",
            "duration": 1.0,
            "seed": 3,
            "buses": "udp_multicast",
            "bus_iface": "hil0",  # the same name in each namespace: one run.json for all
            "telemetry_endpoint": endpoint,
            "run_id": run_id,
        }
    )
    cfg = resolve_buses(cfg)
    assert all(b.endswith(",iface=hil0") for b in cfg.buses), cfg.buses
    d = tmp_path / "rig"
    d.mkdir()
    (d / "run.json").write_text(cfg.to_json())
    (d / "config.json").write_text(cfg.to_json())
    py = sys.executable
    rec = rig.start(
        "rec", py, "-m", "hil.apps.recorder", "--run-id", run_id, "--out", str(d),
        "--listen", endpoint, "--expect-publishers", "2", "--config-json", str(d / "config.json"),
        "--ready-file", str(d / "ready"), "--report", str(d / "recorder.json"),
        log=d / "recorder.log",
    )  # fmt: skip
    _wait_for(lambda: (d / "ready").exists() or rec.poll() is not None, 60, "recorder ready")
    assert rec.poll() is None, (d / "recorder.log").read_text()
    drv = rig.start(
        "drv", py, "-m", "drive_emulator", "--exit-when-stopped", "--config", str(d / "run.json"),
        "--report", str(d / "drives.json"), "--truth", str(d / "truth.npz"),
        log=d / "drive_emulator.log",
    )  # fmt: skip
    ctl = rig.start(
        "ctl", py, "-m", "controller_rt", "--config", str(d / "run.json"),
        "--result", str(d / "result.json"), "--samples", str(d / "samples.npz"),
        log=d / "controller.log",
    )  # fmt: skip
    assert ctl.wait(180) == 0, (d / "controller.log").read_text()[-2000:]
    assert drv.wait(60) == 0, (d / "drive_emulator.log").read_text()[-2000:]
    assert rec.wait(60) == 0, (d / "recorder.log").read_text()[-2000:]
    result = json.loads((d / "result.json").read_text())
    assert result["cycles"] == 2001 and result["trip"] is None
    report = json.loads((d / "recorder.json").read_text())
    assert report["lost"] == 0 and report["gaps"] == 0 and report["received"] > 0, report
    # the same seed on loopback, one machine: the same samples, byte for byte
    base = launch(
        hcfg.from_mapping({"robot": "mistral", "duration": 1.0, "seed": 3}), tmp_path / "lo"
    )
    assert base.status == 0, base.message
    rig_mcap = next(d.glob("*.mcap"))
    a, b = _samples(rig_mcap), _samples(tmp_path / "lo" / "run.mcap")
    assert a == b and len(a) == 8  # controller, truth, six drives


def test_a_study_on_a_dask_cluster_across_namespaces_equals_the_local_run(
    rig: Rig, tmp_path: Path
) -> None:
    sched = f"tcp://{HOSTS['rec']}:8786"
    local = run_matrix(
        "mistral", ["mistral_payload_480"], ["afbsmc", "ffpd"], 0.3, tmp_path / "local",
        workers=2, seed=2, progress=False,
    )  # fmt: skip
    assert [r.status for r in local] == [0, 0], [r.note for r in local]
    rig.start(
        "rec", sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", HOSTS["rec"],
        "--port", "8786", "--no-dashboard", log=tmp_path / "scheduler.log",
    )  # fmt: skip
    for role in ("ctl", "drv"):
        rig.start(
            role, sys.executable, "-m", "distributed.cli.dask_worker", sched, "--nthreads", "1",
            "--nworkers", "1", "--host", HOSTS[role], "--no-dashboard", "--name", role,
            log=tmp_path / f"worker-{role}.log",
        )  # fmt: skip
    remote = tmp_path / "remote"
    argv = [
        sys.executable, "-m", "hil.apps.cli", "study", "--robot", "mistral",
        "--scenario", "mistral_payload_480", "--controller", "afbsmc", "--controller", "ffpd",
        "--duration", "0.3", "--seed", "2", "--scheduler", sched, "--out", str(remote),
    ]  # fmt: skip
    client = rig.start("rec", *argv, log=tmp_path / "client.log")
    assert client.wait(300) == 0, (tmp_path / "client.log").read_text()[-3000:]
    rows = json.loads((remote / "study.json").read_text())
    assert [r["status"] for r in rows] == [0, 0], rows
    skip = {"wall_s", "note"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in rows] == [
        {k: v for k, v in vars(r).items() if k not in skip} for r in local
    ]
