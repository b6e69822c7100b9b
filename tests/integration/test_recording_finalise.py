"""A `hil run` stopped by Ctrl-C keeps a whole ``run.mcap`` and prints its path; each
publisher of a topic gets its own MCAP channel, so no reader sees false gaps."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from hil.apps.analysis.reader import read_recording
from hil.apps.recorder.process import RecorderProcess
from hil.core.bus import BusSpec
from hil.core.telemetry import ZenohOptions, ZenohSink
from hil.core.telemetry.zenoh_config import free_tcp_endpoint
from protocols.telemetry import EVENT_KIND, Event

ROOT = Path(__file__).resolve().parents[2]


def _wait_for(cond, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} within {timeout_s} s")
        time.sleep(0.05)  # polling interval of the wait, not a synchronisation


def test_sigint_to_hil_run_finalises_run_mcap_and_prints_it(
    udp_spec: BusSpec, tmp_path: Path
) -> None:
    run_id = "interrupted"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil.apps.cli",
            "run",
            "--robot",
            "demo2",
            "--duration",
            "600",
            "--bus",
            str(udp_spec),
            "--out",
            str(tmp_path),
            "--set",
            f"run_id={run_id}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=tmp_path,
    )
    run_dir = tmp_path / run_id
    try:
        # the controller writes status.json when its cyclic loop starts
        _wait_for(lambda: (run_dir / "status.json").exists(), 120, "cyclic phase")
        _wait_for(
            lambda: (
                (run_dir / f"{run_id}.mcap").exists()
                and (run_dir / f"{run_id}.mcap").stat().st_size > 50_000
            ),
            60,
            "recorded chunks",
        )
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err.decode()
    mcap = run_dir / "run.mcap"
    assert not (run_dir / f"{run_id}.mcap").exists()
    assert f"recording (run interrupted): {mcap}" in out.decode().splitlines()
    rec = read_recording(str(mcap))
    assert rec.truncated is None  # finished: summary and all
    report = rec.report()
    assert report is not None and report["received"] > 0
    n = rec.count("/controller")
    assert n > 100
    seq = [s.msg.seq for s in rec.topics["/controller"]]
    assert seq == list(range(n))


def test_each_publisher_of_events_has_its_own_channel(tmp_path: Path) -> None:
    ep = free_tcp_endpoint()
    rec = RecorderProcess("ev", str(tmp_path), "--expect-publishers", "2", listen=ep)
    try:
        rec.wait_ready(60)
        sinks = [
            ZenohSink("ev", ZenohOptions(connect=(ep,)), publisher=name, max_delay_s=0.01)
            for name in ("controller", "drives")
        ]
        for s in sinks:
            assert s.wait_matched(20)
        for k in range(30):  # interleaved: each publisher numbers its own events
            for i, s in enumerate(sinks):
                if k % (i + 1) == 0:
                    s.publish("events", Event(kind=EVENT_KIND["EMCY"], text=f"{k}"), k * 1000)
        for s in sinks:
            s.close()
        report = rec.wait_report(60)
    finally:
        rec.close()
    assert report["lost"] == 0 and report["gaps"] == 0
    path = report["files"][0]
    with open(path, "rb") as f:
        data = f.read()
    channels = {}
    for _schema, channel, message in make_reader(io.BytesIO(data)).iter_messages(
        topics=["/events"], log_time_order=False
    ):
        channels.setdefault((channel.id, channel.metadata["publisher"]), []).append(
            message.sequence
        )
    by_pub = {pub: seqs for (_cid, pub), seqs in channels.items()}
    assert len(channels) == 2
    # a stock reader checks MCAP sequences per channel: each one is gapless
    assert by_pub == {"controller": list(range(30)), "drives": list(range(15))}
    merged = read_recording(path)  # hil's reader merges the channels of a topic
    assert merged.count("/events") == 45
    assert sorted(merged.publishers["/events"]) == ["controller", "drives"]
