"""Which frames travel as CAN FD: the one policy every bus edge applies (docs/design.md
§1.6): on a CAN FD bus the PDOs (and anything longer than 8 bytes) go as FD frames with
bit-rate switch, the services (NMT, SYNC, EMCY, SDO, heartbeat) as classic frames."""

from __future__ import annotations

FD_FUNCTIONS = frozenset((0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500))

# the CAN FD data lengths (DLC 0..15 -> bytes)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def is_fd_frame(can_id: int, data: bytes, fd_bus: bool) -> bool:
    """Whether ``(can_id, data)`` goes as a CAN FD frame (with BRS) on this bus."""
    return fd_bus and (len(data) > 8 or (can_id & 0x780) in FD_FUNCTIONS)


def fd_padded_length(n: int) -> int:
    """The smallest CAN FD data length that holds ``n`` bytes (``n`` ≤ 64)."""
    for size in FD_LENGTHS:
        if size >= n:
            return size
    raise ValueError(f"{n} data bytes: a CAN FD frame holds at most 64")
