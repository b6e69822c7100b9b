"""hil calibrate on a tiny budget: the provenance it writes and the bounds it keeps."""

from __future__ import annotations

import json
from pathlib import Path

from hil.apps.calibrate import PARAMETERS, TARGETS
from hil.apps.cli import main
from hil.core.robots.hexapod.params import load_hexapod_preset


def test_tiny_calibration_writes_a_loadable_preset_with_provenance(tmp_path: Path) -> None:
    status = main(
        [
            "calibrate",
            "--robot",
            "foehn",
            "--budget",
            "3",
            "--duration",
            "0.1",
            "--out-dir",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert status in (0, 1)  # 1: a residual above ±25 %, expected on 0.1 s runs
    prov = json.loads((tmp_path / "foehn_calibrated.provenance.json").read_text())
    assert prov["targets_um"] == TARGETS["foehn"]
    assert prov["training_scenario"] == "foehn_nominal"
    assert 1 <= prov["evaluations"] <= 3 and prov["budget"] == 3
    assert "--budget 3" in prov["command"] and prov["date"]
    assert set(prov["fitted"]) == {b.name for b in PARAMETERS} and len(PARAMETERS) <= 5
    for b in PARAMETERS:
        assert b.low <= prov["fitted"][b.name] <= b.high, b.name
        assert prov["bounds"][b.name][:2] == [b.low, b.high] and prov["bounds"][b.name][3]
    for c, r in prov["residuals"].items():
        assert r["target_um"] == TARGETS["foehn"][c] and r["fitted_um"] > 0.0
    assert prov["objective"]["fitted"] <= prov["objective"]["start"]
    params = load_hexapod_preset(tmp_path / "foehn_calibrated.toml")
    for b in PARAMETERS:
        assert abs(getattr(params.plant, b.name) - prov["fitted"][b.name]) <= 1e-5 * b.high
    text = (tmp_path / "foehn_calibrated.toml").read_text()
    assert text.startswith("# foehn_calibrated:") and "residuals, RMSE_q" in text
