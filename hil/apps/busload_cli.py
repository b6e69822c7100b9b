"""``hil bus-load``: the per-cycle bus budget of a configuration (docs/design.md §1.6).

Prints, for each bus, every frame of one CST servo cycle (SYNC, the RPDOs, the TPDOs),
the time it occupies the bus at the configured bit rates (worst-case stuffing), the
total and the load in % of the cycle period. The arithmetic is protocols/busload.py;
this module only chooses the frames of a configuration and formats them. Exit status
1 when a bus is over 100 % (the configuration ``hil run`` would refuse), else 0.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from hil.core.robots.presets import axis_count
from protocols import busload


@dataclass(frozen=True)
class BusReport:
    """The budget of one bus of a configuration."""

    index: int
    axes: int
    budget: busload.BusBudget


def bus_budgets(
    robot: str,
    rate_hz: float = 2000.0,
    fd: bool = True,
    nominal: float = 1e6,
    data: float = 5e6,
    buses: int = 0,
) -> list[BusReport]:
    """The per-cycle budget of each bus of ``robot`` with its axes split evenly.

    Args:
        robot: robot preset name (demo2, mistral, foehn).
        rate_hz: servo cycle rate.
        fd: CAN FD with bit-rate switch (True) or classic CAN.
        nominal: nominal (arbitration) bit rate in bit/s.
        data: CAN FD data-phase bit rate in bit/s (unused on classic CAN).
        buses: number of buses; 0 picks the fewest that fit (as ``hil run`` does).

    Raises:
        ValueError: a bad rate, bit rate or bus count, naming the value.
    """
    if rate_hz <= 0:
        raise ValueError(f"--rate-hz {rate_hz} must be > 0")
    if nominal <= 0 or data <= 0:
        raise ValueError(f"bit rates must be > 0 (nominal {nominal}, data {data})")
    n = axis_count(robot)
    period = 1.0 / rate_hz
    if buses < 0 or (buses and n % buses):
        divisors = [c for c in range(1, n + 1) if n % c == 0]
        raise ValueError(f"--buses {buses}: {robot} has {n} axes; allowed: 0 (auto) or {divisors}")
    if buses == 0:
        buses = n
        for count in range(1, n + 1):
            if n % count:
                continue
            frames = busload.servo_cycle_frames(n // count, fd=fd)
            if busload.budget(frames, period, nominal, data).load <= 1.0:
                buses = count
                break
    per = n // buses
    frames = busload.servo_cycle_frames(per, fd=fd)
    return [BusReport(b, per, busload.budget(frames, period, nominal, data)) for b in range(buses)]


def format_budgets(reports: list[BusReport], fd: bool, nominal: float, data: float) -> str:
    """A table per bus: frame, bytes, kind, time in µs; then total and load."""
    rates = f"{nominal / 1e6:g} Mbit/s" + (f" / {data / 1e6:g} Mbit/s data" if fd else "")
    lines = [f"{'CAN FD (BRS)' if fd else 'classic CAN'}, {rates}"]
    for r in reports:
        b = r.budget
        lines.append(f"bus {r.index}: {r.axes} drives, period {b.period * 1e6:.0f} µs")
        lines.append(f"  {'frame':<10} {'bytes':>5} {'kind':>7} {'time [µs]':>10}")
        for f, t in zip(b.frames, b.times, strict=True):
            kind = "FD" if f.fd else "classic"
            lines.append(f"  {f.name:<10} {f.size:>5} {kind:>7} {t * 1e6:>10.1f}")
        verdict = "OVERLOAD" if b.load > 1.0 else "fits"
        lines.append(
            f"  total {b.total * 1e6:.1f} µs of {b.period * 1e6:.0f} µs: "
            f"load {b.load * 100:.1f} % ({verdict})"
        )
    return "\n".join(lines)


def cmd_bus_load(args: argparse.Namespace) -> int:
    try:
        reports = bus_budgets(
            args.robot, args.rate_hz, args.fd, args.nominal_rate, args.data_rate, args.buses
        )
    except ValueError as exc:
        print(f"hil bus-load: {exc}", file=sys.stderr)
        return 2
    print(format_budgets(reports, args.fd, args.nominal_rate, args.data_rate))
    return 1 if any(r.budget.load > 1.0 for r in reports) else 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "bus-load",
        help="print the per-cycle CAN bus budget of a configuration",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--robot", default="mistral", help="robot preset (default mistral)")
    p.add_argument("--rate-hz", type=float, default=2000.0, help="cycle rate (default 2000)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--fd", dest="fd", action="store_true", default=True, help="CAN FD (default)")
    g.add_argument("--classic", dest="fd", action="store_false", help="classic CAN 2.0")
    p.add_argument(
        "--nominal-rate", type=float, default=1e6, help="nominal bit rate, bit/s (default 1e6)"
    )
    p.add_argument(
        "--data-rate", type=float, default=5e6, help="CAN FD data bit rate, bit/s (default 5e6)"
    )
    p.add_argument(
        "--buses", type=int, default=0, help="number of buses (default 0: the fewest that fit)"
    )
    p.set_defaults(func=cmd_bus_load)
