"""Recorder and inline ZenohSink in one process; metrics from a recording vs in memory."""

from __future__ import annotations

import io
import os
import threading

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from hil.apps.analysis.reader import read_recording, recover
from hil.apps.analysis.report import analyze_recording
from hil.apps.recorder.core import Recorder, RecorderConfig
from hil.core.metrics import tracking_metrics
from hil.core.telemetry import MemorySink, ZenohOptions, ZenohSink
from hil.core.telemetry.synthetic import SyntheticRun
from hil.core.telemetry.zenoh_config import free_tcp_endpoint
from hil.core.timing import timing_stats


def _record(tmp_path, run: SyntheticRun, run_id: str, **cfg_kw) -> dict:
    ep = free_tcp_endpoint()
    rec = Recorder(
        RecorderConfig(
            run_id=run_id,
            out_dir=str(tmp_path),
            options=ZenohOptions(listen=(ep,)),
            metadata={"config": '{"k_alpha": 356.0472}'},
            expect_publishers=1,
            **cfg_kw,
        )
    )
    rec.start()
    result: dict = {}
    t = threading.Thread(target=lambda: result.update(rec.run()))
    t.start()
    sink = ZenohSink(
        run_id, ZenohOptions(connect=(ep,)), publisher="ctl", offload=False, congestion="block"
    )
    try:
        assert sink.wait_matched(20.0)
        for k in range(run.n_cycles):
            run.publish_cycle(sink, k)
    finally:
        sink.close()
        t.join(30.0)
    assert not t.is_alive()
    return result


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    run = SyntheticRun(n_cycles=500, seed=11)
    report = _record(tmp, run, "m1", chunk_size=16_000)  # many chunks
    return run, report, os.path.join(tmp, "m1.mcap")


def test_metrics_from_recording_equal_metrics_from_arrays(recorded):
    run, report, path = recorded
    assert report["lost"] == 0
    a = analyze_recording(read_recording(path))
    ref = tracking_metrics(
        run.q_d, run.q, run.torque, run.qdot, 356.0472, run.period, run.x_d - run.x
    )
    assert a.tracking is not None
    assert a.period == pytest.approx(run.period, rel=1e-12)
    for name in ("rmse_q", "rmse_t", "rmse_r", "peak_torque", "energy"):
        assert getattr(a.tracking, name) == pytest.approx(getattr(ref, name), rel=1e-12), name
    assert a.tracking.rmse_axis == pytest.approx(ref.rmse_axis, rel=1e-12)
    assert a.tracking.samples == run.n_cycles
    t = (run.t_ns - run.t_ns[0]) * 1e-9
    ts = timing_stats({"compute_ns": run.compute}, run.missed, t)
    assert a.timing is not None
    assert a.timing.misses == ts.misses == int(run.missed.sum())
    assert a.timing.quantities["compute_ns"] == ts.quantities["compute_ns"]
    assert a.timing.last_miss_time == ts.last_miss_time
    assert a.timing.longest_miss_run == ts.longest_miss_run


def test_recording_decodes_from_its_own_schema_like_foxglove(recorded):
    """Decode with the FileDescriptorSet stored in the file only (what Foxglove does)."""
    run, _, path = recorded
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        torques = [
            list(m.torque) for _, _, _, m in reader.iter_decoded_messages(topics=["/controller"])
        ]
    np.testing.assert_array_equal(np.array(torques), run.torque)


def test_memory_sink_and_recording_hold_the_same_samples(recorded):
    run, _, path = recorded
    mem = MemorySink()
    for k in range(run.n_cycles):
        run.publish_cycle(mem, k)
    r = read_recording(path)
    for topic in run.topics():
        got = r.messages("/" + topic)
        assert got == mem.messages(topic)  # protobuf equality: every field


def test_split_by_size_keeps_every_sample(tmp_path):
    run = SyntheticRun(n_cycles=800, seed=5)
    report = _record(tmp_path, run, "split", split_bytes=40_000, chunk_size=16_000)
    assert len(report["files"]) >= 3
    total = {t: 0 for t in run.topics()}
    seqs: list[int] = []
    for path in report["files"]:
        r = read_recording(path)
        assert r.truncated is None and r.metadata["run"]["run_id"] == "split"
        for t in run.topics():
            total[t] += r.count("/" + t)
        seqs += [s.sequence for s in r.topics.get("/controller", [])]
    assert all(n == run.n_cycles for n in total.values())
    assert seqs == list(range(run.n_cycles))


def test_recover_of_a_file_cut_anywhere_gives_a_valid_prefix(recorded, tmp_path):
    run, _, path = recorded
    with open(path, "rb") as f:
        data = f.read()
    for frac in (0.3, 0.7, 0.999):
        cut = os.path.join(tmp_path, f"cut{frac}.mcap")
        with open(cut, "wb") as f:
            f.write(data[: int(len(data) * frac)])
        out = os.path.join(tmp_path, f"fixed{frac}.mcap")
        res = recover(cut, out)
        assert res.truncated is not None
        with open(out, "rb") as f:
            assert make_reader(io.BytesIO(f.read())).get_summary() is not None
        fixed = read_recording(out)
        seqs = [s.sequence for s in fixed.topics.get("/controller", [])]
        assert seqs == list(range(len(seqs)))
        if frac < 0.99:  # a cut inside the data section: some chunks whole, some lost
            assert 0 < len(seqs) < run.n_cycles
        assert (
            fixed.messages("/controller")
            == read_recording(path).messages("/controller")[: len(seqs)]
        )
