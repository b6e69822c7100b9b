"""FaultyBus on real python-can buses in one process: a ``virtual`` pair on a fresh
channel, and the loopback ``udp_multicast`` bus for select() on the wrapper."""

from __future__ import annotations

import select
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest

from hil.core.bus import BusSpec, make_bus
from hil.core.faults.bus import FaultyBus, injection_log, wrap_buses
from hil.core.faults.schedule import WireFault, parse_fault, parse_schedule


class Clock:
    def __init__(self) -> None:
        self.ns = 5_000_000_000

    def __call__(self) -> int:
        return self.ns

    def advance(self, s: float) -> None:
        self.ns += round(s * 1e9)


def rule(**kw: Any) -> WireFault:
    f = parse_fault(kw)
    assert isinstance(f, WireFault)
    return f


def msg(cob: int, i: int) -> can.Message:
    return can.Message(arbitration_id=cob, data=i.to_bytes(4, "little"), is_extended_id=False)


def drain(bus: can.BusABC) -> list[tuple[int, int]]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append((m.arbitration_id, int.from_bytes(m.data, "little")))
    return out


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    spec = BusSpec("virtual", f"faults-{uuid.uuid4().hex[:8]}")
    a, b = make_bus(spec), make_bus(spec)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def test_tx_loss_and_duplicate_reach_the_other_bus_exactly(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    faults = [
        rule(kind="loss", name="l", cob_ids=[0x201], probability=0.2),
        rule(kind="duplicate", name="d", cob_ids=[0x202], every=4),
    ]
    fa = FaultyBus(a, faults, seed=11)
    for i in range(200):
        fa.send(msg(0x201, i))
        fa.send(msg(0x202, i))
    got = drain(b)
    lost = {i.match for i in fa.injections if i.rule == "l"}
    dup = [i.match for i in fa.injections if i.rule == "d"]
    assert 0 < len(lost) < 200
    assert [i for c, i in got if c == 0x201] == [i for i in range(200) if i not in lost]
    assert dup == list(range(0, 200, 4))
    expect_202 = sorted(list(range(200)) + dup)
    assert [i for c, i in got if c == 0x202] == expect_202
    assert fa.injector.summary() == {"l": len(lost), "d": 50}


def test_rx_delay_is_not_delivered_before_due_on_a_controlled_clock(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    clock = Clock()
    fb = FaultyBus(b, [rule(kind="delay", direction="rx", frames=[0], delay_s=0.01)], 0, clock)
    a.send(msg(0x181, 1))
    a.send(msg(0x181, 2))
    assert drain(fb) == [(0x181, 2)]
    assert fb.pending() == 1
    clock.advance(0.0099)
    assert drain(fb) == []
    clock.advance(0.0001)
    assert drain(fb) == [(0x181, 1)]
    assert fb.releases[0].held_ns == 10_000_000


def test_tx_delay_is_sent_by_a_later_recv_call_of_the_sender(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    clock = Clock()
    fa = FaultyBus(a, [rule(kind="delay", frames=[0], delay_s=0.002)], 0, clock)
    fa.send(msg(0x201, 7))
    assert drain(b) == []
    clock.advance(0.002)
    assert fa.recv(0.0) is None  # the sender only listens, and that releases the frame
    assert drain(b) == [(0x201, 7)]


def test_recv_waits_for_a_held_frame_no_longer_than_its_due_time(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    fb = FaultyBus(b, [rule(kind="delay", direction="rx", delay_s=0.05)], 0)
    a.send(msg(0x181, 3))
    got = fb.recv(10.0)
    assert got is not None and int.from_bytes(got.data, "little") == 3
    assert time.monotonic_ns() >= fb.injections[0].t_ns + 50_000_000
    assert fb.releases[0].held_ns >= 50_000_000


def test_filters_of_the_wrapper_apply_after_the_faults(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    f = rule(kind="wrong_cob_id", direction="rx", cob_ids=[0x201], new_cob_id=0x301, frames=[1])
    fb = FaultyBus(b, [f], 0, can_filters=[{"can_id": 0x201, "can_mask": 0x7FF}])
    for i in range(3):
        a.send(msg(0x201, i))
    assert drain(fb) == [(0x201, 0), (0x201, 2)]  # the re-addressed frame is filtered out
    assert fb.injections[0].details == {"from": 0x201, "to": 0x301}


def test_flush_delivers_held_frames_and_shutdown_counts_what_it_discards(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    clock = Clock()
    fa = FaultyBus(a, [rule(kind="delay", delay_frames=5)], 0, clock)
    fa.send(msg(0x201, 1))
    fa.send(msg(0x201, 2))
    assert fa.pending() == 2
    fa.flush()
    assert drain(b) == [(0x201, 1), (0x201, 2)]
    fa.send(msg(0x201, 3))
    fa.shutdown()
    assert fa.discarded == 1
    assert drain(b) == []


def test_wrap_buses_applies_the_rules_of_each_process_and_bus() -> None:
    spec = BusSpec("virtual", f"faults-{uuid.uuid4().hex[:8]}")
    sched = parse_schedule(
        {
            "seed": 4,
            "fault": [
                {"kind": "loss", "name": "m1", "at": "controller", "bus": 1, "count": 1},
                {"kind": "loss", "name": "d", "at": "drive_emulator", "count": 1},
            ],
        }
    )
    buses = [make_bus(spec), make_bus(spec)]
    peer = make_bus(spec)
    try:
        wrapped = wrap_buses(buses, sched, "controller", seed=99)
        assert wrapped[0] is buses[0]
        assert isinstance(wrapped[1], FaultyBus) and wrapped[1].injector.seed == 4
        wrapped[1].send(msg(0x201, 1))
        wrapped[1].send(msg(0x201, 2))
        assert drain(peer) == [(0x201, 2)]
        assert [i.rule for i in injection_log(wrapped)] == ["m1"]
        assert injection_log(wrapped)[0].bus == "controller/1"
    finally:
        for bus in [*wrapped, peer]:
            bus.shutdown()


def test_select_on_the_wrapper_wakes_for_queued_and_due_frames(udp_spec: BusSpec) -> None:
    a, b = make_bus(udp_spec), make_bus(udp_spec)
    faults = [
        rule(kind="delay", direction="rx", cob_ids=[0x181], delay_s=0.2),
        rule(kind="duplicate", direction="rx", cob_ids=[0x182]),
    ]
    fb = FaultyBus(b, faults, 0)
    try:
        assert fb.fileno() != b.fileno()  # the epoll descriptor, not the socket's
        a.send(msg(0x182, 1))
        r, _, _ = select.select([fb], [], [], 5.0)
        assert r == [fb]
        assert fb.recv(0.0) is not None
        # the socket is empty now, yet the duplicate is queued: select must say so
        r, _, _ = select.select([fb], [], [], 0.0)
        assert r == [fb]
        assert fb.recv(0.0) is not None
        r, _, _ = select.select([fb], [], [], 0.0)
        assert r == []
        a.send(msg(0x181, 2))
        got = None
        deadline = time.monotonic() + 5.0
        while got is None and time.monotonic() < deadline:
            r, _, _ = select.select([fb], [], [], 5.0)
            assert r == [fb]
            got = fb.recv(0.0)  # None on the first wake-up: the frame arrived, but is held
        assert got is not None and int.from_bytes(got.data, "little") == 2
        (inj,) = [i for i in fb.injections if i.kind == "delay"]
        assert time.monotonic_ns() >= inj.t_ns + 200_000_000
        r, _, _ = select.select([fb], [], [], 0.0)
        assert r == []
    finally:
        fb.shutdown()
        a.shutdown()


def test_service_releases_due_tx_frames_for_a_loop_that_sleeps(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    a, b = pair
    clock = Clock()
    fa = FaultyBus(a, [rule(kind="delay", frames=[0], delay_s=0.00075)], 0, clock)
    fa.send(msg(0x201, 9))
    assert fa.next_due_ns() == clock.ns + 750_000
    fa.service()
    assert drain(b) == []
    clock.ns = fa.next_due_ns() or 0
    fa.service()
    assert drain(b) == [(0x201, 9)]
    assert fa.next_due_ns() is None and fa.pending() == 0
