"""The timed bus model: arbitration order and transmission times of a real CAN bus."""

from __future__ import annotations

import threading

import can
import pytest

from hil.core.bus_timing import TimedMedium, arbitration_key
from protocols import busload


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def frame(cob: int, n: int, fd: bool = True, ext: bool = False) -> can.Message:
    return can.Message(
        arbitration_id=cob, data=bytes(n), is_extended_id=ext, is_fd=fd, bitrate_switch=fd
    )


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_a_servo_cycle_takes_the_budget_time_in_priority_order() -> None:
    clock = ManualClock()
    medium = TimedMedium(1e6, 5e6, clock=clock)
    master, drive, logger = medium.attach(), medium.attach(), medium.attach()
    # everything queued at t = 0, drives' TPDOs first: arbitration, not send order, rules
    for n in (3, 2, 1):
        drive.send(frame(0x180 + n, 12))
    master.send(frame(0x080, 0, fd=False))
    for n in (1, 2, 3):
        master.send(frame(0x200 + n, 4))
    assert drain(logger) == []  # nothing has been on the wire yet
    clock.t = 1.0
    got = drain(logger)
    ids = [m.arbitration_id for m in got]
    assert ids == [0x080, 0x181, 0x182, 0x183, 0x201, 0x202, 0x203]
    bud = busload.budget(busload.servo_cycle_frames(3), 500e-6)
    assert got[-1].timestamp == pytest.approx(bud.total)  # 394.6 µs: back to back
    assert got[0].timestamp == pytest.approx(55e-6)  # SYNC, classic, 0 bytes
    assert got[1].timestamp - got[0].timestamp == pytest.approx(busload.frame_time(12, True))
    assert medium.busy_time == pytest.approx(bud.total) and medium.frames == 7
    # senders do not hear their own frames
    assert [m.arbitration_id for m in drain(drive)] == [0x080, 0x201, 0x202, 0x203]
    assert [m.arbitration_id for m in drain(master)] == [0x181, 0x182, 0x183]


def test_a_frame_on_the_wire_is_not_preempted_and_idle_time_is_kept() -> None:
    clock = ManualClock()
    medium = TimedMedium(500e3, 2e6, clock=clock)
    a, b, rx = medium.attach(), medium.attach(), medium.attach()
    a.send(frame(0x700, 8, fd=False))  # starts at 0 on an idle bus
    clock.t = 10e-6
    b.send(frame(0x001, 0, fd=False))  # higher priority, but the bus is busy
    clock.t = 1e-3
    b.send(frame(0x002, 64))  # after the bus went idle: starts when sent
    clock.t = 1.0
    got = drain(rx)
    assert [m.arbitration_id for m in got] == [0x700, 0x001, 0x002]
    t700 = busload.frame_time(8, False, 500e3)
    assert got[0].timestamp == pytest.approx(t700)  # 270 µs at 500 kbit/s
    assert got[1].timestamp == pytest.approx(t700 + busload.frame_time(0, False, 500e3))
    assert got[2].timestamp == pytest.approx(1e-3 + busload.frame_time(64, True, 500e3, 2e6))


def test_standard_beats_extended_with_the_same_base_id() -> None:
    std, ext = frame(0x123, 0, fd=False), frame(0x123 << 18 | 5, 0, fd=False, ext=True)
    assert arbitration_key(std) < arbitration_key(ext)
    assert arbitration_key(frame(0x122 << 18, 0, ext=True)) < arbitration_key(std)


def test_blocking_recv_on_the_wall_clock_and_filters() -> None:
    medium = TimedMedium(1e6, 5e6)
    tx = medium.attach()
    rx = medium.attach(can_filters=[{"can_id": 0x181, "can_mask": 0x7FF, "extended": False}])
    got: list[can.Message | None] = []
    t = threading.Thread(target=lambda: got.append(rx.recv(5.0)))
    t.start()
    tx.send(frame(0x182, 12))  # filtered out
    tx.send(frame(0x181, 12))
    t.join(10.0)
    assert got and got[0] is not None and got[0].arbitration_id == 0x181
    with pytest.raises(can.CanOperationError):
        tx.send(frame(0x100, 12, fd=False))
    rx.shutdown()
    tx.shutdown()
