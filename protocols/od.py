"""The object dictionary of an emulated CiA 402 drive (docs/design.md §1.1), with EDS export.

An :class:`ObjectDictionary` holds typed entries keyed by (index, subindex). Reads and
writes check existence, access and range and raise :class:`SdoAbortError` with the
CiA 301 abort code, so the SDO server only has to forward it. Values are Python ints
in the entry's native unit (drive units: increments, per mille, µs, ms).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import IntEnum


class DataType(IntEnum):
    """CANopen data type codes (as written in an EDS)."""

    BOOLEAN = 0x0001
    INTEGER8 = 0x0002
    INTEGER16 = 0x0003
    INTEGER32 = 0x0004
    UNSIGNED8 = 0x0005
    UNSIGNED16 = 0x0006
    UNSIGNED32 = 0x0007
    VISIBLE_STRING = 0x0009  # read-only text (0x1008..0x100A): served by segmented upload


_FORMATS: dict[DataType, str] = {
    DataType.BOOLEAN: "<B",
    DataType.INTEGER8: "<b",
    DataType.INTEGER16: "<h",
    DataType.INTEGER32: "<i",
    DataType.UNSIGNED8: "<B",
    DataType.UNSIGNED16: "<H",
    DataType.UNSIGNED32: "<I",
}


def type_size(dtype: DataType) -> int:
    """Bytes of a value of a fixed-size type (0 for a string: its length is its own)."""
    if dtype is DataType.VISIBLE_STRING:
        return 0
    return struct.calcsize(_FORMATS[dtype])


def type_bits(dtype: DataType) -> int:
    return 8 * type_size(dtype)


def type_bounds(dtype: DataType) -> tuple[int, int]:
    bits = type_bits(dtype)
    if dtype in (DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32):
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if dtype is DataType.BOOLEAN:
        return 0, 1
    if dtype is DataType.VISIBLE_STRING:
        return 0, 0
    return 0, (1 << bits) - 1


def pack_value(dtype: DataType, value: int) -> bytes:
    return struct.pack(_FORMATS[dtype], value)


def unpack_value(dtype: DataType, data: bytes) -> int:
    return int(struct.unpack(_FORMATS[dtype], data)[0])


class AbortCode(IntEnum):
    """SDO abort codes (CiA 301) this project answers."""

    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    COMMAND_SPECIFIER = 0x05040001
    BLOCK_SIZE = 0x05040002
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    OBJECT_DOES_NOT_EXIST = 0x06020000
    CANNOT_MAP = 0x06040041
    PDO_LENGTH_EXCEEDED = 0x06040042
    GENERAL_INCOMPATIBILITY = 0x06040043
    LENGTH_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    SUBINDEX_DOES_NOT_EXIST = 0x06090011
    VALUE_RANGE = 0x06090030
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    GENERAL = 0x08000000
    DATA_STORE = 0x08000020
    DEVICE_STATE = 0x08000022


class SdoAbortError(Exception):
    """An SDO request refused with a CiA 301 abort code."""

    def __init__(self, code: AbortCode, index: int, subindex: int, detail: str = "") -> None:
        self.code = code
        self.index = index
        self.subindex = subindex
        msg = f"SDO abort 0x{int(code):08X} ({code.name}) at 0x{index:04X}:{subindex:02X}"
        super().__init__(f"{msg}: {detail}" if detail else msg)


class Access(IntEnum):
    RO = 0
    WO = 1
    RW = 2
    CONST = 3


@dataclass
class Entry:
    """One object dictionary variable."""

    index: int
    subindex: int
    name: str
    dtype: DataType
    access: Access = Access.RW
    default: int = 0
    low: int | None = None
    high: int | None = None
    pdo_mappable: bool = False
    text: str = ""  # the content of a VISIBLE_STRING entry (its ``value`` stays 0)
    value: int = field(init=False)
    type_range: tuple[int, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.value = self.default
        self.type_range = type_bounds(self.dtype)

    @property
    def bounds(self) -> tuple[int, int]:
        lo, hi = type_bounds(self.dtype)
        return (lo if self.low is None else self.low, hi if self.high is None else self.high)


WriteHook = Callable[[Entry, int], None]
ReadHook = Callable[[Entry], None]


class ObjectDictionary:
    """Typed entries keyed by (index, subindex), with CiA 301 access checks.

    ``on_write`` hooks run after a successful write (for example to rebuild a PDO map);
    a hook may raise :class:`SdoAbortError` to refuse the value, which is then rolled back.
    ``on_read`` hooks run before an SDO read of an index and refresh the entry from the
    device's current state (docs/design.md §1.1): the device's own hot path never pays
    for them, only the SDO server does.
    """

    def __init__(self, name: str = "device") -> None:
        self.name = name
        self._entries: dict[tuple[int, int], Entry] = {}
        self._object_names: dict[int, str] = {}
        self._hooks: dict[int, list[WriteHook]] = {}
        self._read_hooks: dict[int, ReadHook] = {}

    def add(self, entry: Entry, object_name: str | None = None) -> Entry:
        key = (entry.index, entry.subindex)
        if key in self._entries:
            raise ValueError(f"object 0x{entry.index:04X}:{entry.subindex:02X} defined twice")
        self._entries[key] = entry
        if object_name is not None:
            self._object_names[entry.index] = object_name
        return entry

    def add_var(self, index: int, name: str, dtype: DataType, **kw: object) -> Entry:
        return self.add(Entry(index, 0, name, dtype, **kw), object_name=name)  # type: ignore[arg-type]

    def on_write(self, index: int, hook: WriteHook) -> None:
        self._hooks.setdefault(index, []).append(hook)

    def on_read(self, index: int, hook: ReadHook) -> None:
        """``hook(entry)`` refreshes an entry of ``index`` before each SDO read of it."""
        self._read_hooks[index] = hook

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self._entries

    def __iter__(self) -> Iterator[Entry]:
        return iter(sorted(self._entries.values(), key=lambda e: (e.index, e.subindex)))

    def indices(self) -> list[int]:
        return sorted({i for i, _ in self._entries})

    def object_name(self, index: int) -> str:
        if index in self._object_names:
            return self._object_names[index]
        return self.entry(index, 0).name

    def subentries(self, index: int) -> list[Entry]:
        return [e for e in self if e.index == index]

    def entry(self, index: int, subindex: int) -> Entry:
        e = self._entries.get((index, subindex))
        if e is None:
            if any(i == index for i, _ in self._entries):
                raise SdoAbortError(AbortCode.SUBINDEX_DOES_NOT_EXIST, index, subindex)
            raise SdoAbortError(AbortCode.OBJECT_DOES_NOT_EXIST, index, subindex)
        return e

    # -- typed access for the device itself (no access checks) --
    def get(self, index: int, subindex: int = 0) -> int:
        return self.entry(index, subindex).value

    def set(self, index: int, subindex: int, value: int) -> None:
        """Device-internal write: bypasses access rights (e.g. statusword), not range."""
        e = self.entry(index, subindex)
        lo, hi = e.type_range
        if not lo <= value <= hi:
            raise ValueError(
                f"0x{index:04X}:{subindex:02X} {e.name}: {value} outside the {e.dtype.name} range"
            )
        e.value = int(value)

    def set_power_on(self, index: int, subindex: int, value: int) -> None:
        """Make ``value`` this device's power-on value of an entry (the value now and the
        one the NMT resets restore): the configuration a device comes up with."""
        self.set(index, subindex, value)
        self.entry(index, subindex).default = int(value)

    def parameters(self) -> dict[tuple[int, int], int]:
        """The values of every writable parameter (RW, not process data): what 0x1010 stores."""
        return {
            (e.index, e.subindex): e.value
            for e in self._entries.values()
            if e.access in (Access.RW, Access.WO) and not e.pdo_mappable
        }

    def restore(
        self,
        low: int = 0x0000,
        high: int = 0xFFFF,
        stored: dict[tuple[int, int], int] | None = None,
        keep: frozenset[int] = frozenset(),
    ) -> None:
        """Every entry of the indices ``low``..``high`` back to its power-on value: the
        value in ``stored`` (0x1010), else its default; indices in ``keep`` untouched.
        No write hook runs: the device rebuilds what depends on them itself."""
        stored = stored or {}
        for key, e in self._entries.items():
            if low <= e.index <= high and e.index not in keep:
                e.value = stored.get(key, e.default)

    # -- SDO-facing access (checked) --
    def read_bytes(self, index: int, subindex: int) -> bytes:
        e = self.entry(index, subindex)
        if e.access is Access.WO:
            raise SdoAbortError(AbortCode.WRITE_ONLY, index, subindex)
        hook = self._read_hooks.get(index)
        if hook is not None:
            hook(e)
        if e.dtype is DataType.VISIBLE_STRING:
            return e.text.encode("ascii")
        return pack_value(e.dtype, e.value)

    def writable(self, index: int, subindex: int) -> Entry:
        """The entry, if an SDO client may write it (else the abort a write would get)."""
        e = self.entry(index, subindex)
        if e.access in (Access.RO, Access.CONST):
            raise SdoAbortError(AbortCode.READ_ONLY, index, subindex)
        return e

    def write_bytes(self, index: int, subindex: int, data: bytes) -> None:
        e = self.writable(index, subindex)
        size = type_size(e.dtype)
        if len(data) != size:
            raise SdoAbortError(
                AbortCode.LENGTH_MISMATCH,
                index,
                subindex,
                f"{e.name} is {e.dtype.name} ({size} bytes), got {len(data)} bytes",
            )
        value = unpack_value(e.dtype, data)
        lo, hi = e.bounds
        if value > hi:
            raise SdoAbortError(AbortCode.VALUE_TOO_HIGH, index, subindex, f"{value} > {hi}")
        if value < lo:
            raise SdoAbortError(AbortCode.VALUE_TOO_LOW, index, subindex, f"{value} < {lo}")
        old = e.value
        e.value = value
        try:
            for hook in self._hooks.get(index, ()):
                hook(e, value)
        except SdoAbortError:
            e.value = old
            raise

    # -- EDS export --
    def to_eds(self, vendor: str = "pkm-hil", product: str = "emulated CiA 402 drive") -> str:
        """The dictionary as an EDS (CiA 306) text that standard CANopen tools import."""
        lines = [
            "[FileInfo]",
            f"FileName={product.replace(' ', '_')}.eds",
            "FileVersion=1",
            "FileRevision=0",
            "EDSVersion=4.0",
            f"Description={product}",
            "CreatedBy=pkm-hil",
            "",
            "[DeviceInfo]",
            f"VendorName={vendor}",
            f"ProductName={product}",
            "BaudRate_1000=1",
            "SimpleBootUpSlave=1",
            "Granularity=8",
            f"NrOfRXPDO={sum(1 for i in self.indices() if 0x1400 <= i <= 0x15FF)}",
            f"NrOfTXPDO={sum(1 for i in self.indices() if 0x1800 <= i <= 0x19FF)}",
            "LSS_Supported=0",
            "",
        ]
        mandatory = [i for i in self.indices() if i in (0x1000, 0x1001, 0x1018)]
        optional = [i for i in self.indices() if i not in mandatory and not 0x2000 <= i < 0x6000]
        manufacturer = [i for i in self.indices() if 0x2000 <= i < 0x6000]
        for title, group in (
            ("MandatoryObjects", mandatory),
            ("OptionalObjects", optional),
            ("ManufacturerObjects", manufacturer),
        ):
            lines.append(f"[{title}]")
            lines.append(f"SupportedObjects={len(group)}")
            lines.extend(f"{n + 1}=0x{idx:04X}" for n, idx in enumerate(group))
            lines.append("")
        for idx in self.indices():
            subs = self.subentries(idx)
            if len(subs) == 1 and subs[0].subindex == 0:
                lines.extend(_eds_var(f"{idx:04X}", subs[0], subs[0].name))
                continue
            lines += [
                f"[{idx:04X}]",
                f"ParameterName={self.object_name(idx)}",
                "ObjectType=0x9",
                f"SubNumber={len(subs)}",
                "",
            ]
            for e in subs:
                lines.extend(_eds_var(f"{idx:04X}sub{e.subindex:X}", e, e.name))
        return "\n".join(lines) + "\n"


_ACCESS_EDS = {Access.RO: "ro", Access.WO: "wo", Access.RW: "rw", Access.CONST: "const"}


def _eds_var(section: str, e: Entry, name: str) -> list[str]:
    out = [
        f"[{section}]",
        f"ParameterName={name}",
        "ObjectType=0x7",
        f"DataType=0x{int(e.dtype):04X}",
        f"AccessType={_ACCESS_EDS[e.access]}",
        f"DefaultValue={e.text}"
        if e.dtype is DataType.VISIBLE_STRING
        else f"DefaultValue=0x{e.default & 0xFFFFFFFF:X}"
        if e.default >= 0
        else f"DefaultValue={e.default}",
        f"PDOMapping={1 if e.pdo_mappable else 0}",
    ]
    if e.low is not None:
        out.append(f"LowLimit={e.low}")
    if e.high is not None:
        out.append(f"HighLimit={e.high}")
    out.append("")
    return out
