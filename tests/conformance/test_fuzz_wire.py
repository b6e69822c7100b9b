"""Robustness over the wire: seeded random frames into a running ``python -m drive_emulator``.

10,000 frames of tests/conformance/fuzz_frames.py (every COB-ID range, CAN FD lengths) go
from a plain python-can bus onto the in-host ``hil_fast`` bus at a bounded rate (bursts of
50 with 10 ms between: at most 5,000 frames/s) while the stock ``canopen`` master is
connected. The process must survive them, still answer NMT, and after a reset node pass
the PDO conformance sequence through canopen; it then ends on SIGTERM with exit code 0
and counts the frames that were none of its drives' as unknown. (100,000 frames in
process, with a check of every frame's effect: test_fuzz_unit.py.) ``HIL_FUZZ_WIRE_FRAMES``
sets another count for a longer campaign, e.g. ``HIL_FUZZ_WIRE_FRAMES=100000 pytest
tests/conformance/test_fuzz_wire.py`` (about 20 s of frames at the rate bound).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from hil.core.bus import BusSpec, make_bus
from tests.conformance.fuzz_frames import frames
from tests.conformance.test_conformance_pdo_sdo_canopen import remap_and_check
from tests.integration.test_interop_canopen import WAIT_S, canopen_and_drives

SEED, BURST = 12, 50
COUNT = int(os.environ.get("HIL_FUZZ_WIRE_FRAMES", "10000"))


@pytest.fixture
def drive(fast_spec: BusSpec, tmp_path: Path) -> Iterator[dict[str, Any]]:
    with canopen_and_drives(fast_spec, tmp_path) as ctx:
        ctx["spec"] = fast_spec
        yield ctx


def test_random_frames_over_the_wire_then_conformance(drive: dict[str, Any]) -> None:
    node: canopen.BaseNode402 = drive["node"]
    network: canopen.Network = drive["network"]
    proc: subprocess.Popen[bytes] = drive["proc"]
    fuzz = make_bus(drive["spec"])
    try:
        for i, (_kind, cob, data) in enumerate(frames(SEED, COUNT, (1, 2))):
            fuzz.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False, is_fd=True))
            if i % BURST == BURST - 1:
                time.sleep(0.01)  # the rate bound, not a pass/fail criterion
    finally:
        fuzz.shutdown()
    time.sleep(0.5)  # let the answers to the last frames pass before canopen's next request
    assert proc.poll() is None
    network.nmt.state = "RESET"  # every node: back to the power-on dictionary
    node.nmt.wait_for_bootup(WAIT_S)
    remap_and_check(node, network)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(WAIT_S) == 0
    report = json.loads((drive["dir"] / "drives.json").read_text())
    assert report["unknown_frames"] > 1000
