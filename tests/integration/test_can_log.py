"""``hil run --can-log``: the frames of a run, read back with python-can's readers."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can
import pytest

from hil.apps.cli import main
from hil.apps.run import launch
from hil.core.bus import BusSpec
from hil.core.canlog import FrameLog, read_log
from hil.core.config import RunConfig


@pytest.mark.slow
def test_candump_log_of_a_run_counts_one_sync_rpdo_tpdo_per_cycle(
    udp_spec: BusSpec, tmp_path: Path
) -> None:
    cfg = RunConfig(robot="demo2", buses=(str(udp_spec),), duration=0.25, record=False)
    out = launch(cfg, tmp_path, can_log=tmp_path / "frames.log")
    assert out.status == 0, out.message
    r, d = out.result, out.drives
    assert r is not None and d is not None
    msgs = read_log(tmp_path / "frames.log")
    counts = Counter(m.arbitration_id for m in msgs)
    syncs = r.enable_cycles + r.cycles + r.stop_cycles
    assert r.cycles == 500
    assert counts[0x080] == syncs
    for node in (1, 2):
        drive = d.drives[str(node)]
        assert drive.syncs == syncs
        assert counts[0x180 + node] == syncs  # TPDO1 answered on every SYNC
        assert counts[0x200 + node] == drive.rpdos == syncs
        assert counts[0x700 + node] >= 1  # boot-up and heartbeats
    assert counts[0x000] >= 2  # NMT start and stop
    assert set(m.channel for m in msgs) == {"can0"}
    # the PDOs went as CAN FD with bit-rate switch, the services as classic frames
    pdos = [m for m in msgs if m.arbitration_id in (0x181, 0x182, 0x201, 0x202)]
    assert all(m.is_fd and m.bitrate_switch for m in pdos)
    assert {len(m.data) for m in pdos} == {4, 12}
    assert not any(m.is_fd for m in msgs if m.arbitration_id == 0x080)
    times = [m.timestamp for m in msgs]
    assert times == sorted(times)


def test_asc_log_keeps_channel_fd_flags_and_data(tmp_path: Path) -> None:
    spec = BusSpec("virtual", f"canlog-{tmp_path.name}")
    flog = FrameLog([spec], tmp_path / "frames.asc")
    sender = can.Bus(interface="virtual", channel=spec.channel, protocol=can.CanProtocol.CAN_FD)
    sent = [
        can.Message(arbitration_id=0x181, data=bytes(range(12)), is_extended_id=False,
                    is_fd=True, bitrate_switch=True),
        can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x201, data=b"\x0f\x00\x10\x00", is_extended_id=False,
                    is_fd=True, bitrate_switch=True),
    ]  # fmt: skip
    for m in sent:
        sender.send(m)
    sender.shutdown()
    counts = flog.close()
    assert counts == {("can0", 0x181): 1, ("can0", 0x080): 1, ("can0", 0x201): 1}
    back = read_log(tmp_path / "frames.asc")
    assert [(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch) for m in back] == [
        (m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch) for m in sent
    ]
    assert {m.channel for m in back} == {0}


def test_bad_suffix_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(
        ["run", "--robot", "demo2", "--out", str(tmp_path), "--can-log", str(tmp_path / "x.txt")]
    )
    assert status == 2
    assert "must be .log or .asc" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
