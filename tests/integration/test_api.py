"""hil.apps.api: a run started and read from Python, without the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.apps import api
from hil.core.validate import ValidationError


def test_api_run_returns_the_typed_result(tmp_path: Path) -> None:
    res = api.run({"robot": "demo2", "duration": 0.2, "seed": 3}, out=tmp_path)
    assert res.ok, res.message
    assert res.result is not None and res.result.cycles == 400
    assert res.result.excluded_cycles == 0
    assert res.drives is not None and sorted(res.drives.drives) == ["1", "2"]
    assert res.recording == res.run_dir / "run.mcap" and res.recording.stat().st_size > 0


def test_api_refuses_a_bad_name_before_starting(tmp_path: Path) -> None:
    with pytest.raises(ValidationError) as err:
        api.run({"robot": "demo2", "controller": "afbsmc"}, out=tmp_path)
    assert err.value.field == "controller" and "pd" in err.value.allowed
    assert not any(tmp_path.iterdir())
