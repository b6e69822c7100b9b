"""hil run records by default: the MCAP read back gives the run's own figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.apps.analysis.reader import field_array, read_recording
from hil.apps.analysis.report import analyze
from hil.apps.run import launch
from hil.core.bus import BusSpec
from hil.core.config import RunConfig


def test_recording_of_a_run_reproduces_its_metrics(udp_spec: BusSpec, tmp_path: Path) -> None:
    out = launch(RunConfig(robot="demo2", buses=(str(udp_spec),), duration=0.5), tmp_path)
    assert out.status == 0, out.message
    r = out.result
    assert r is not None
    rec = r.recorder
    assert rec.lost == 0 and rec.gaps == 0
    mcap = tmp_path / "run.mcap"
    a = analyze(str(mcap))
    assert a.tracking is not None
    # the same arrays, the same functions: equal to the last bit of a float print
    assert a.tracking.rmse_q == pytest.approx(r.rmse_q, rel=1e-12)
    assert list(a.tracking.max_abs_axis) == pytest.approx(r.max_abs_axis, rel=1e-12)
    assert a.tracking.peak_torque == pytest.approx(r.peak_torque, rel=1e-12)
    # per-cycle samples: what the controller logged is what the recording holds
    samples = np.load(tmp_path / "samples.npz")
    recording = read_recording(str(mcap))
    ctl = recording.messages("/controller")
    assert len(ctl) == r.cycles == 1000
    assert np.array_equal(field_array(ctl, "q"), samples["q"])
    assert np.array_equal(field_array(ctl, "torque"), samples["torque"])
    seq = field_array(ctl, "seq")
    assert np.array_equal(seq, np.arange(len(ctl)))
    # every drive published every cycle it served, and the truth rides along
    for node in (1, 2):
        assert len(recording.messages(f"/drive/{node}")) == out.drives.drives[str(node)].syncs
    assert len(recording.messages("/truth")) == out.drives.cycles
    kinds = [e["kind"] for e in a.events]
    assert kinds.count("RUN_START") == 1 and kinds.count("RUN_END") == 1
