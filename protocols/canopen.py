"""CANopen (CiA 301) COB-IDs and the small service codecs: NMT, SYNC, heartbeat, EMCY.

Everything here maps between ``(can_id, data)`` and typed values; nothing touches a bus.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # server -> client
SDO_RX_BASE = 0x600  # client -> server
HEARTBEAT_BASE = 0x700

MAX_NODE_ID = 127


class Function(IntEnum):
    """What a COB-ID is for, in the predefined connection set."""

    NMT = 0
    SYNC = 1
    EMCY = 2
    TPDO1 = 3
    TPDO2 = 4
    TPDO3 = 5
    TPDO4 = 6
    RPDO1 = 7
    RPDO2 = 8
    RPDO3 = 9
    RPDO4 = 10
    SDO_TX = 11
    SDO_RX = 12
    HEARTBEAT = 13
    UNKNOWN = 14


def check_node_id(node: int) -> int:
    """Return ``node`` if it is a valid CANopen node id (1..127), else raise ValueError."""
    if not isinstance(node, int) or not 1 <= node <= MAX_NODE_ID:
        raise ValueError(f"node id {node!r} is not allowed: expected an integer in 1..127")
    return node


def _check_pdo_number(n: int) -> int:
    if not isinstance(n, int) or not 1 <= n <= 4:
        raise ValueError(f"PDO number {n!r} is not allowed: expected 1..4")
    return n


def tpdo_id(n: int, node: int) -> int:
    """COB-ID of TPDO n (1..4) of ``node``."""
    return TPDO_BASE[_check_pdo_number(n) - 1] + check_node_id(node)


def rpdo_id(n: int, node: int) -> int:
    """COB-ID of RPDO n (1..4) of ``node``."""
    return RPDO_BASE[_check_pdo_number(n) - 1] + check_node_id(node)


def emcy_id(node: int) -> int:
    return EMCY_BASE + check_node_id(node)


def heartbeat_id(node: int) -> int:
    return HEARTBEAT_BASE + check_node_id(node)


def sdo_rx_id(node: int) -> int:
    """COB-ID the SDO server of ``node`` listens on (client -> server)."""
    return SDO_RX_BASE + check_node_id(node)


def sdo_tx_id(node: int) -> int:
    """COB-ID the SDO server of ``node`` answers on (server -> client)."""
    return SDO_TX_BASE + check_node_id(node)


_RANGES: tuple[tuple[int, Function], ...] = (
    (0x180, Function.TPDO1),
    (0x200, Function.RPDO1),
    (0x280, Function.TPDO2),
    (0x300, Function.RPDO2),
    (0x380, Function.TPDO3),
    (0x400, Function.RPDO3),
    (0x480, Function.TPDO4),
    (0x500, Function.RPDO4),
    (0x580, Function.SDO_TX),
    (0x600, Function.SDO_RX),
    (0x700, Function.HEARTBEAT),
)


def split_cob_id(can_id: int) -> tuple[Function, int]:
    """(function, node id) of a COB-ID in the predefined connection set; node 0 if none."""
    if can_id == NMT_ID:
        return Function.NMT, 0
    if can_id == SYNC_ID:
        return Function.SYNC, 0
    if EMCY_BASE < can_id <= EMCY_BASE + MAX_NODE_ID:
        return Function.EMCY, can_id - EMCY_BASE
    for base, fn in _RANGES:
        if base < can_id <= base + MAX_NODE_ID:
            return fn, can_id - base
    return Function.UNKNOWN, 0


# --- NMT --------------------------------------------------------------------------------


class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as a heartbeat reports them."""

    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def encode_nmt(command: NmtCommand, node: int = 0) -> bytes:
    """NMT frame payload; node 0 addresses every node."""
    if node != 0:
        check_node_id(node)
    return bytes((int(command), node))


def decode_nmt(data: bytes) -> tuple[NmtCommand, int]:
    if len(data) != 2:
        raise ValueError(f"NMT frame must carry 2 bytes, got {len(data)}")
    if data[1] > MAX_NODE_ID:
        raise ValueError(f"NMT node id {data[1]} is not allowed: expected 0 (all) or 1..127")
    try:
        return NmtCommand(data[0]), data[1]
    except ValueError:
        raise ValueError(f"unknown NMT command specifier 0x{data[0]:02X}") from None


def nmt_after(state: NmtState, command: NmtCommand) -> NmtState:
    """The NMT state of a node after ``command`` (resets land in pre-operational)."""
    if command is NmtCommand.START:
        return NmtState.OPERATIONAL
    if command is NmtCommand.STOP:
        return NmtState.STOPPED
    return NmtState.PRE_OPERATIONAL


# --- SYNC -------------------------------------------------------------------------------

SYNC_COUNTER_MAX = 240


def encode_sync(counter: int | None = None) -> bytes:
    """SYNC payload: empty, or the 1-byte counter 1..240 (0x1019 overflow = 240)."""
    if counter is None:
        return b""
    if not 1 <= counter <= SYNC_COUNTER_MAX:
        raise ValueError(f"SYNC counter {counter} outside 1..{SYNC_COUNTER_MAX}")
    return bytes((counter,))


def decode_sync(data: bytes) -> int | None:
    if len(data) == 0:
        return None
    if len(data) != 1:
        raise ValueError(f"SYNC carries 0 or 1 byte, got {len(data)}")
    if not 1 <= data[0] <= SYNC_COUNTER_MAX:
        raise ValueError(f"SYNC counter {data[0]} outside 1..{SYNC_COUNTER_MAX}")
    return data[0]


def next_sync_counter(counter: int) -> int:
    return 1 if counter >= SYNC_COUNTER_MAX else counter + 1


# --- heartbeat --------------------------------------------------------------------------


def encode_heartbeat(state: NmtState) -> bytes:
    return bytes((int(state),))


def decode_heartbeat(data: bytes) -> NmtState:
    if len(data) != 1:
        raise ValueError(f"heartbeat carries 1 byte, got {len(data)}")
    try:
        return NmtState(data[0] & 0x7F)
    except ValueError:
        raise ValueError(f"unknown heartbeat state 0x{data[0]:02X}") from None


# --- EMCY -------------------------------------------------------------------------------


class EmcyCode(IntEnum):
    """Emergency error codes used by the emulated drives (CiA 301 / 402)."""

    NO_ERROR = 0x0000
    GENERIC = 0x1000
    CURRENT = 0x2300
    VOLTAGE = 0x3200
    TEMPERATURE = 0x4200
    SYNC_TIMEOUT = 0x8100  # communication, generic: SYNC not received within 1.5 x 0x1006
    HEARTBEAT_LOSS = 0x8130
    PDO_LENGTH_SHORT = 0x8210
    PDO_LENGTH_LONG = 0x8220
    RPDO_TIMEOUT = 0x8250
    OVERSPEED = 0x8400  # CiA 402 "velocity speed controller": actual speed beyond 0x6080
    FOLLOWING_ERROR = 0x8611
    EXTERNAL = 0x9000


class ErrorRegister(IntEnum):
    GENERIC = 1 << 0
    CURRENT = 1 << 1
    VOLTAGE = 1 << 2
    TEMPERATURE = 1 << 3
    COMMUNICATION = 1 << 4
    PROFILE = 1 << 5
    MANUFACTURER = 1 << 7


def error_register_bits(code: int) -> int:
    """The error register (0x1001) bits an active error ``code`` sets (CiA 301 error code
    classes): bit 0 always, plus current 0x2xxx, voltage 0x3xxx, temperature 0x4xxx,
    communication 0x81xx/0x82xx, device profile 0x86xx-0x8Fxx (CiA 402 monitoring, e.g.
    following error 0x8611) and manufacturer 0xFFxx."""
    if not 0 <= code <= 0xFFFF:
        raise ValueError(f"EMCY error code {code!r} outside 0x0000..0xFFFF")
    if code == 0:
        return 0
    bits = int(ErrorRegister.GENERIC)
    top = code >> 12
    if top == 0x2:
        bits |= ErrorRegister.CURRENT
    elif top == 0x3:
        bits |= ErrorRegister.VOLTAGE
    elif top == 0x4:
        bits |= ErrorRegister.TEMPERATURE
    elif code >> 8 in (0x81, 0x82):
        bits |= ErrorRegister.COMMUNICATION
    elif top == 0x8:
        bits |= ErrorRegister.PROFILE
    elif code >> 8 == 0xFF:
        bits |= ErrorRegister.MANUFACTURER
    return bits


# CAN-IDs CiA 301 reserves for NMT, SYNC, SDO, heartbeat and LSS: no EMCY or PDO uses them
_RESTRICTED_IDS = (
    (0x000, 0x000),
    (0x001, 0x07F),
    (0x101, 0x180),
    (0x581, 0x5FF),
    (0x601, 0x67F),
    (0x6E0, 0x6FF),
    (0x701, 0x77F),
    (0x780, 0x7FF),
)


def is_restricted_id(can_id: int) -> bool:
    """Whether an 11-bit CAN-ID is one CiA 301 forbids for EMCY and PDOs."""
    return any(lo <= can_id <= hi for lo, hi in _RESTRICTED_IDS)


COB_INVALID = 1 << 31  # bit 31 of a COB-ID word (EMCY, PDO): the object does not exist


def cob_id_write_error(old: int, new: int) -> str | None:
    """Why CiA 301 refuses the COB-ID word ``new`` over ``old`` (0x1014, 0x14xx:1,
    0x18xx:1), or None if it may be written: bits 11..29 must be 0 (11-bit CAN-IDs), a
    valid word must not use a restricted CAN-ID, and the CAN-ID changes only while the
    object is invalid (bit 31 set before, or in, the write)."""
    if new & 0x3FFFF800:
        return f"0x{new:08X}: 11-bit CAN-IDs only"
    if new & COB_INVALID:
        return None
    can_id = new & 0x7FF
    if is_restricted_id(can_id):
        return f"CAN-ID 0x{can_id:03X} is restricted"
    if not old & COB_INVALID and can_id != old & 0x7FF:
        return "the CAN-ID changes only while bit 31 is set"
    return None


@dataclass(frozen=True)
class Emcy:
    code: int
    register: int
    info: bytes = b"\x00" * 5


_EMCY = struct.Struct("<HB5s")


def encode_emcy(e: Emcy) -> bytes:
    if len(e.info) > 5:
        raise ValueError("EMCY manufacturer field holds 5 bytes at most")
    if not 0 <= e.code <= 0xFFFF:
        raise ValueError(f"EMCY error code {e.code!r} outside 0x0000..0xFFFF")
    if not 0 <= e.register <= 0xFF:
        raise ValueError(f"EMCY error register {e.register!r} outside 0x00..0xFF")
    return _EMCY.pack(e.code, e.register, e.info.ljust(5, b"\x00"))


def decode_emcy(data: bytes) -> Emcy:
    if len(data) != 8:
        raise ValueError(f"EMCY frame carries 8 bytes, got {len(data)}")
    code, reg, info = _EMCY.unpack(data)
    return Emcy(code, reg, info)
