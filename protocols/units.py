"""Wire units and sizes that both ends of the bus must agree on, defined once.

The drive's objects carry positions in encoder increments and torques in per mille of
the rated torque (0x6076); code everywhere else works in SI. These are the only
conversions between the two (docs/design.md §1.1), and the CAN FD frame sizes are the
only valid data lengths (docs/design.md §1.6). Pure arithmetic: works on floats and on
numpy arrays alike.
"""

from __future__ import annotations

from typing import Any

#: encoder increments per motor revolution (a 20-bit single-turn encoder)
COUNTS_PER_REV = 1 << 20

#: the data lengths a CAN FD frame can have (DLC 0..15)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def fd_length(n: int) -> int:
    """The smallest valid CAN FD data length that holds ``n`` bytes (n <= 64)."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"{n} bytes do not fit one CAN FD frame (64 at most)")


def torque_from_permille(permille: Any, rated_torque: Any) -> Any:
    """N·m from a torque object (0x6071, 0x6077, 0x6072) in per mille of ``rated_torque``."""
    return permille * 1e-3 * rated_torque


def permille_from_torque(torque: Any, rated_torque: Any) -> Any:
    """Per mille of ``rated_torque`` from N·m, unrounded (the caller rounds and saturates)."""
    return torque / rated_torque * 1e3
