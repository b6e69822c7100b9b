"""Bus-time arithmetic for classic CAN and CAN FD (docs/design.md §1.6).

Worst-case bit stuffing throughout. Times are in seconds; bit rates in bit/s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from protocols.units import FD_LENGTHS

FD_NOMINAL_BITS = 34  # SOF, 11-bit id, RRS, IDE, FDF, res, BRS, then ACK, EOF, IFS at nominal


def fd_length(n: int) -> int:
    """The CAN FD frame length (a valid DLC size) that carries ``n`` bytes."""
    if n < 0:
        raise ValueError(f"a frame cannot carry {n} bytes")
    for size in FD_LENGTHS:
        if n <= size:
            return size
    raise ValueError(f"{n} bytes do not fit one CAN FD frame (64 at most)")


def classic_bits(n: int) -> int:
    """Bits on the wire of a classic CAN 2.0A data frame with n bytes, worst-case stuffing,
    including the 3-bit interframe space: 47 + 8n + floor((34 + 8n − 1)/4)."""
    if not 0 <= n <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 bytes, got {n}")
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def fd_data_phase_bits(n: int) -> int:
    """Bits sent at the data rate in an ISO CAN FD frame of n bytes (n a valid length):
    ESI + DLC (5), data with worst-case dynamic stuffing, stuff count (4), CRC (17 up to
    16 bytes, 21 above) and its fixed stuff bits (one per 4 bits: 6 or 7)."""
    size = fd_length(n)
    crc, fixed = (17, 6) if size <= 16 else (21, 7)
    head = 5 + 8 * size
    return head + (head - 1) // 4 + 4 + crc + fixed


def frame_time(
    n: int, fd: bool, nominal: float = 1e6, data: float = 5e6, brs: bool = True
) -> float:
    """Seconds one frame of n data bytes occupies the bus."""
    if not fd:
        return classic_bits(n) / nominal
    rate = data if brs else nominal
    return FD_NOMINAL_BITS / nominal + fd_data_phase_bits(n) / rate


@dataclass(frozen=True)
class Frame:
    """One frame per cycle in a bus budget."""

    name: str
    size: int
    fd: bool = True


@dataclass(frozen=True)
class BusBudget:
    frames: tuple[Frame, ...]
    times: tuple[float, ...]
    period: float

    @property
    def total(self) -> float:
        return sum(self.times)

    @property
    def load(self) -> float:
        """Fraction of the period the bus is busy (1.0 = 100 %)."""
        return self.total / self.period


def budget(
    frames: Sequence[Frame], period: float, nominal: float = 1e6, data: float = 5e6
) -> BusBudget:
    """The per-cycle bus time of ``frames`` on one bus."""
    times = tuple(frame_time(f.size, f.fd, nominal, data) for f in frames)
    return BusBudget(tuple(frames), times, period)


def servo_cycle_frames(
    axes: int,
    fd: bool = True,
    rpdo_bytes: int = 4,
    tpdo_bytes: int = 12,
    shared_rpdo: bool = False,
) -> list[Frame]:
    """The frames of one CST servo cycle on one bus: SYNC (classic, empty), the RPDOs
    (one per axis, or one shared frame carrying every axis' slot) and the TPDOs (on
    classic CAN the 12-byte TPDO is split in two 6-byte frames, docs/design.md §1.1)."""
    frames = [Frame("SYNC", 0, fd=False)]
    if shared_rpdo:
        frames.append(Frame(f"RPDO x{axes}", axes * rpdo_bytes, fd=fd))
    else:
        frames += [Frame(f"RPDO{i + 1}", rpdo_bytes, fd=fd) for i in range(axes)]
    for i in range(axes):
        if fd or tpdo_bytes <= 8:
            frames.append(Frame(f"TPDO{i + 1}", tpdo_bytes, fd=fd))
        else:
            frames += [Frame(f"TPDO1.{i + 1}", 6, fd=False), Frame(f"TPDO2.{i + 1}", 6, fd=False)]
    return frames


class BusOverloadError(ValueError):
    """A configuration whose per-cycle bus time exceeds the period."""


def check_load(b: BusBudget, allow_overload: bool = False, label: str = "bus") -> None:
    """Refuse a budget over 100 % with its numbers, unless explicitly allowed."""
    if b.load > 1.0 and not allow_overload:
        raise BusOverloadError(
            f"{label}: {len(b.frames)} frames take {b.total * 1e6:.1f} µs per cycle, "
            f"{b.load * 100:.0f} % of the {b.period * 1e6:.0f} µs period; split the axes over "
            "more buses, raise the bit rates, lower the rate, or pass --allow-bus-overload"
        )
