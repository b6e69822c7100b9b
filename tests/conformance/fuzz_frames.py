"""Seeded random CAN frames over every COB-ID range, for the robustness tests (issue 12
item 6; docs/design.md §1.2): shared by the in-process fuzz and the one over the wire.

Each frame is (kind, COB-ID, payload). Kinds follow the predefined connection set: NMT,
SYNC, EMCY, TPDO, RPDO, SDO requests and answers, heartbeat, and identifiers outside it.
Half of the NMT, RPDO and SDO frames are well formed (a real command, a mapped length, a
request for an object the drives have), so they reach deep into the drives; the others
are noise of any length. SDO writes never carry the 0x1010 "save" signature, so a reset
node still brings back the power-on dictionary.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Iterator, Sequence

from protocols import canopen as co
from protocols.drive_od import SAVE_SIGNATURE, build_drive_od
from protocols.units import FD_LENGTHS

KINDS = ("nmt", "sync", "emcy", "tpdo", "rpdo", "sdo", "sdo_answer", "heartbeat", "unknown")
NMT_COMMANDS = tuple(int(c) for c in co.NmtCommand)
# expedited and segmented upload/download, abort, block upload/download and their steps
SDO_COMMANDS = (0x40, 0x40, 0x23, 0x27, 0x2B, 0x2F, 0x21, 0x00, 0x10, 0x60, 0x70, 0x80)
SDO_COMMANDS += (0xA4, 0xA3, 0xA2, 0xA1, 0xC2, 0xC1, 0x81)
# the drives' indices, so that SDO requests hit real objects half of the time
OD_KEYS = sorted((e.index, e.subindex) for e in build_drive_od(1, 1000))


def _noise(rng: random.Random, lengths: Sequence[int] = FD_LENGTHS) -> bytes:
    return rng.randbytes(rng.choice(lengths))


def _sdo(rng: random.Random) -> bytes:
    if rng.random() < 0.5:
        return _noise(rng, (8, 8, 8, 0, 4, 7, 12))
    index, sub = rng.choice(OD_KEYS)
    cmd = rng.choice(SDO_COMMANDS)
    value = rng.randrange(1 << 32)
    if value == SAVE_SIGNATURE:
        value += 1
    return struct.pack("<BHBI", cmd, index, sub, value)


def frames(seed: int, count: int, nodes: Sequence[int]) -> Iterator[tuple[str, int, bytes]]:
    """``count`` frames of seed ``seed``; the targeted drives are ``nodes``."""
    rng = random.Random(seed)
    for _ in range(count):
        kind = rng.choice(KINDS)
        node = rng.choice(nodes) if rng.random() < 0.7 else rng.randrange(1, 128)
        if kind == "nmt":
            if rng.random() < 0.5:
                data = bytes((rng.choice(NMT_COMMANDS), rng.choice((0, *nodes, 3, 127))))
            else:
                data = _noise(rng, range(9))
            yield kind, co.NMT_ID, data
        elif kind == "sync":
            data = rng.choice((b"", bytes((rng.randrange(256),)), _noise(rng)))
            yield kind, co.SYNC_ID, data
        elif kind == "emcy":
            yield kind, co.emcy_id(node), _noise(rng, range(9))
        elif kind == "tpdo":
            yield kind, co.tpdo_id(rng.randrange(1, 5), node), _noise(rng)
        elif kind == "rpdo":
            n = rng.randrange(1, 5) if rng.random() < 0.3 else 1
            data = rng.randbytes(4) if rng.random() < 0.5 else _noise(rng)
            yield kind, co.rpdo_id(n, node), data
        elif kind == "sdo":
            yield kind, co.sdo_rx_id(node), _sdo(rng)
        elif kind == "sdo_answer":
            yield kind, co.sdo_tx_id(node), _noise(rng, (8,))
        elif kind == "heartbeat":
            yield kind, co.heartbeat_id(node), _noise(rng, range(3))
        else:
            yield kind, rng.randrange(0x800), _noise(rng)
