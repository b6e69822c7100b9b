"""Real Zenoh, a real recorder process, a ZenohSink with its forwarder process.

Each test uses its own loopback port, peer mode, scouting off, so parallel tests do not
hear each other; every wait is on a condition (a line from a process) with a timeout.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import pytest

from hil.apps.analysis.reader import field_array, read_recording
from hil.apps.recorder.process import RecorderProcess
from hil.apps.telemetry_cli import register
from hil.core.telemetry import ZenohOptions, ZenohSink
from hil.core.telemetry.synthetic import SyntheticRun
from hil.core.telemetry.zenoh_config import free_tcp_endpoint


@pytest.fixture
def endpoint() -> str:
    return free_tcp_endpoint()


def _start(run_id: str, out: str, endpoint: str, *extra: str) -> RecorderProcess:
    rec = RecorderProcess(run_id, out, *extra, listen=endpoint)
    rec.wait_ready(60.0)
    return rec


def test_recording_equals_what_was_published(tmp_path, endpoint):
    run = SyntheticRun(n_cycles=600, seed=3)
    rec = _start(
        "r1",
        str(tmp_path),
        endpoint,
        "--expect-publishers",
        "1",
        "--scenario",
        "S1",
        "--seed",
        "3",
        "--meta",
        "controller=afbsmc",
    )
    try:
        sink = ZenohSink("r1", ZenohOptions(connect=(endpoint,)), publisher="ctl")
        assert sink.wait_matched(60.0)
        for k in range(run.n_cycles):
            run.publish_cycle(sink, k)
        run.event(sink, 599, "TRIP", "following error axis 3", node=3, code=0x8611)
        sink.close()
        report = rec.wait_report(60.0)
    finally:
        rec.close()
    short = [s for s in report["streams"] if s.get("lost") or s["gaps"] or s["dropped"]]
    assert (report["lost"], report["dropped"], report["gaps"]) == (0, 0, 0), short
    per_topic = {s["topic"]: s for s in report["streams"]}
    assert set(per_topic) == set(run.topics()) | {"events"}
    for topic in run.topics():
        assert per_topic[topic]["published"] == run.n_cycles == per_topic[topic]["received"]

    r = read_recording(os.path.join(tmp_path, "r1.mcap"))
    assert r.truncated is None
    for topic in run.topics():
        assert r.count("/" + topic) == run.n_cycles
    c = r.messages("/controller")
    np.testing.assert_array_equal(field_array(c, "t_ns"), run.t_ns)
    np.testing.assert_array_equal(field_array(c, "seq"), np.arange(run.n_cycles))
    for name in ("q_d", "q", "qdot", "e", "e_dot", "torque", "gains", "x_d", "x"):
        np.testing.assert_array_equal(field_array(c, name), getattr(run, name))
    assert list(c[0].gain_names) == run.gain_names
    samples = r.topics["/controller"]
    assert [s.log_time for s in samples] == run.t_ns.tolist()
    assert [s.sequence for s in samples] == list(range(run.n_cycles))
    tm = r.messages("/timing")
    np.testing.assert_array_equal(field_array(tm, "compute_ns"), run.compute)
    np.testing.assert_array_equal(field_array(tm, "missed").astype(bool), run.missed)
    d3 = r.messages("/drive/3")
    np.testing.assert_array_equal(field_array(d3, "position"), run.q[:, 2])
    ev = r.messages("/events")
    assert len(ev) == 1 and ev[0].text == "following error axis 3" and ev[0].code == 0x8611
    meta = r.metadata["run"]
    assert (meta["scenario"], meta["seed"], meta["controller"]) == ("S1", "3", "afbsmc")
    assert r.report() is not None and r.report()["lost"] == 0


def test_gaps_are_reported_exactly(tmp_path, endpoint):
    run = SyntheticRun(n_cycles=300, seed=1)
    skipped = {7, 8, 9, 150, 299}  # one hole of 3, one of 1, and the very last sample
    rec = _start("gaps", str(tmp_path), endpoint, "--expect-publishers", "1")
    try:
        sink = ZenohSink("gaps", ZenohOptions(connect=(endpoint,)), publisher="ctl")
        assert sink.wait_matched(60.0)
        for k in range(run.n_cycles):
            if k in skipped:
                sink.skip("controller")
                continue
            run.publish_cycle(sink, k)
        sink.close()
        report = rec.wait_report(60.0)
    finally:
        rec.close()
    ctl = next(s for s in report["streams"] if s["topic"] == "controller")
    # holes inside the sequence: {7,8,9} and {150}; the last one only the end of
    # stream reveals
    assert (ctl["gaps"], ctl["dropped"]) == (2, 4)
    assert (ctl["published"], ctl["received"], ctl["lost"]) == (300, 295, 5)
    assert ctl["lost_at_source"] == 5
    others = [s for s in report["streams"] if s["topic"] != "controller"]
    assert all(s["lost"] == 0 and s["gaps"] == 0 for s in others)
    r = read_recording(os.path.join(tmp_path, "gaps.mcap"))
    seqs = [s.sequence for s in r.topics["/controller"]]
    assert seqs == [k for k in range(300) if k not in skipped]


def test_sigkill_loses_at_most_the_unflushed_part_and_recover_repairs(tmp_path, endpoint):
    run = SyntheticRun(n_cycles=400, seed=2)
    rec = _start("kill", str(tmp_path), endpoint, "--flush-interval", "0.05")
    per_cycle = len(run.topics())
    try:
        sink = ZenohSink(
            "kill", ZenohOptions(connect=(endpoint,)), publisher="ctl", max_delay_s=0.01
        )
        assert sink.wait_matched(60.0)
        for k in range(200):
            run.publish_cycle(sink, k)
        first = 200 * per_cycle
        # wait until everything of the first half is in complete chunks on disk
        while True:
            line = rec.wait_line("recorder flushed")
            if int(line.split()[-1]) >= first:
                break
        persisted = int(line.split()[-1])
        for k in range(200, 400):
            run.publish_cycle(sink, k)
        rec.kill()
        sink.close()
    finally:
        rec.close()
    path = os.path.join(tmp_path, "kill.mcap")
    broken = read_recording(path)
    assert broken.truncated is not None  # no summary, no footer: the reader says so
    n_before = sum(broken.count(t) for t in broken.topics if t != "/recorder/stats")
    assert persisted <= n_before <= 400 * per_cycle

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    out = os.path.join(tmp_path, "fixed.mcap")
    args = parser.parse_args(["recover", path, out])
    assert args.func(args) == 0
    from mcap.reader import make_reader

    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()  # a seeking reader needs a valid summary
    assert summary is not None
    fixed = read_recording(out)
    assert fixed.truncated is None
    n_fixed = sum(fixed.count(t) for t in fixed.topics if t != "/recorder/stats")
    assert n_fixed == n_before
    seqs = [s.sequence for s in fixed.topics["/controller"]]
    assert seqs == list(range(len(seqs)))  # a prefix, in order, nothing invented
    assert fixed.metadata["run"]["run_id"] == "kill"
