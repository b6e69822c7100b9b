"""PDO mapping codec (CiA 301): one :class:`PdoMap` object encodes and decodes a PDO.

A mapping is a list of (index, subindex, bit length) entries, as stored in 0x16xx /
0x1Axx sub 1..8 (``index << 16 | subindex << 8 | bits``). The drive and the master
build the same :class:`PdoMap` from the same mapping, so they cannot drift apart.
Dummy entries (indices 0x0002..0x0007) skip bytes, which lets several drives share one
frame (each maps its own slot, dummies elsewhere).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

from protocols.od import DataType, type_bits

DUMMY_TYPES: dict[int, DataType] = {
    0x0002: DataType.INTEGER8,
    0x0003: DataType.INTEGER16,
    0x0004: DataType.INTEGER32,
    0x0005: DataType.UNSIGNED8,
    0x0006: DataType.UNSIGNED16,
    0x0007: DataType.UNSIGNED32,
}
_CODE = {
    (DataType.INTEGER8, 8): "b",
    (DataType.UNSIGNED8, 8): "B",
    (DataType.BOOLEAN, 8): "B",
    (DataType.INTEGER16, 16): "h",
    (DataType.UNSIGNED16, 16): "H",
    (DataType.INTEGER32, 32): "i",
    (DataType.UNSIGNED32, 32): "I",
}
_PAD = {8: "x", 16: "2x", 32: "4x"}


@dataclass(frozen=True)
class MapEntry:
    index: int
    subindex: int
    bits: int

    @property
    def is_dummy(self) -> bool:
        return self.index in DUMMY_TYPES and self.subindex == 0

    def encode(self) -> int:
        """The U32 stored in a mapping parameter sub-index."""
        return (self.index << 16) | (self.subindex << 8) | self.bits

    @classmethod
    def decode(cls, word: int) -> MapEntry:
        return cls((word >> 16) & 0xFFFF, (word >> 8) & 0xFF, word & 0xFF)


class PdoLengthError(ValueError):
    """A PDO payload whose length does not match its mapping."""

    def __init__(self, expected: int, got: int) -> None:
        self.expected = expected
        self.got = got
        self.too_short = got < expected
        super().__init__(f"PDO payload of {got} bytes, mapping needs {expected}")


class PdoMap:
    """Encoder/decoder for one PDO mapping; types come from ``dtypes[(index, sub)]``."""

    def __init__(
        self, entries: Sequence[MapEntry], dtypes: dict[tuple[int, int], DataType]
    ) -> None:
        if len(entries) > 8:
            raise ValueError(f"a PDO maps at most 8 entries, got {len(entries)}")
        fmt = "<"
        self.entries = tuple(entries)
        self.objects: tuple[tuple[int, int], ...] = tuple(
            (e.index, e.subindex) for e in entries if not e.is_dummy
        )
        for e in entries:
            if e.is_dummy:
                if e.bits not in _PAD or type_bits(DUMMY_TYPES[e.index]) != e.bits:
                    raise ValueError(f"dummy entry 0x{e.index:04X} with {e.bits} bits")
                fmt += _PAD[e.bits]
                continue
            dtype = dtypes.get((e.index, e.subindex))
            if dtype is None:
                raise KeyError(f"mapped object 0x{e.index:04X}:{e.subindex:02X} has no type")
            code = _CODE.get((dtype, e.bits))
            if code is None:
                raise ValueError(
                    f"0x{e.index:04X}:{e.subindex:02X} is {dtype.name}, cannot map {e.bits} bits"
                )
            fmt += code
        self._struct = struct.Struct(fmt)
        self.size = self._struct.size
        if self.size > 64:
            raise ValueError(f"PDO mapping of {self.size} bytes exceeds 64 (CAN FD)")

    def encode(self, *values: int) -> bytes:
        """Pack one value per non-dummy entry, in mapping order."""
        try:
            return self._struct.pack(*values)
        except struct.error as exc:
            names = ", ".join(f"0x{i:04X}:{s:02X}" for i, s in self.objects)
            raise ValueError(
                f"PDO values {values!r} do not fit the mapping ({names}): {exc}"
            ) from None

    def decode(self, data: bytes) -> tuple[int, ...]:
        """Unpack a payload; raises :class:`PdoLengthError` on a wrong length."""
        if len(data) != self.size:
            raise PdoLengthError(self.size, len(data))
        return self._struct.unpack(data)

    @classmethod
    def from_words(cls, words: Sequence[int], dtypes: dict[tuple[int, int], DataType]) -> PdoMap:
        return cls([MapEntry.decode(w) for w in words], dtypes)
