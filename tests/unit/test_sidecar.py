"""The status helper process: the cyclic phase's status file and log line, off the loop."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hil.core.reports import Phase, read_status
from hil.core.sidecar import StatusSidecar


def test_the_helper_writes_the_status_and_the_log_line_and_ends_with_the_pipe(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "status.json"
    helper = StatusSidecar(str(path), "controller_rt INFO: ")
    helper.announce(17, "cyclic loop started")
    deadline = time.monotonic() + 10.0
    while read_status(path) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    st = read_status(path)
    assert st is not None and st.phase is Phase.CYCLIC and st.cycle == 17
    assert helper.close() == 0
    assert "controller_rt INFO: cyclic loop started" in capfd.readouterr().err


def test_without_a_status_path_only_the_line_is_written(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    helper = StatusSidecar(None, "x: ")
    helper.announce(3, "hello")
    assert helper.close() == 0
    assert "x: hello" in capfd.readouterr().err
    assert list(tmp_path.iterdir()) == []
