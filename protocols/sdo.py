"""Expedited SDO (CiA 301): the request/response codec and a server over an object dictionary.

Only expedited transfers (≤ 4 data bytes) are served; a segmented or block request is
refused with abort 0x05040001. Payloads are always 8 bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from protocols.od import AbortCode, ObjectDictionary, SdoAbortError, type_size

_HDR = struct.Struct("<BHB4s")


class SdoKind(IntEnum):
    DOWNLOAD = 1  # write
    UPLOAD = 2  # read
    ABORT = 3
    DOWNLOAD_ACK = 4
    UPLOAD_DATA = 5


@dataclass(frozen=True)
class SdoFrame:
    kind: SdoKind
    index: int
    subindex: int
    data: bytes = b""
    abort_code: int = 0
    size_indicated: bool = True


def _expedited(ccs: int, index: int, subindex: int, data: bytes) -> bytes:
    n = len(data)
    if not 1 <= n <= 4:
        raise ValueError(f"an expedited SDO carries 1..4 data bytes, got {n}")
    cmd = (ccs << 5) | ((4 - n) << 2) | 0x03
    return _HDR.pack(cmd, index, subindex, data.ljust(4, b"\x00"))


def encode_download(index: int, subindex: int, data: bytes) -> bytes:
    """Client → server: write ``data`` (1..4 bytes) to index:subindex."""
    return _expedited(1, index, subindex, data)


def encode_upload_request(index: int, subindex: int) -> bytes:
    """Client → server: read index:subindex."""
    return _HDR.pack(0x40, index, subindex, b"\x00" * 4)


def encode_download_response(index: int, subindex: int) -> bytes:
    return _HDR.pack(0x60, index, subindex, b"\x00" * 4)


def encode_upload_response(index: int, subindex: int, data: bytes) -> bytes:
    return _expedited(2, index, subindex, data)


def encode_abort(index: int, subindex: int, code: int) -> bytes:
    return _HDR.pack(0x80, index, subindex, struct.pack("<I", code))


def _data_of(cmd: int, payload: bytes) -> bytes:
    if cmd & 0x02 and cmd & 0x01:  # expedited with size indicated
        return payload[: 4 - ((cmd >> 2) & 0x03)]
    if cmd & 0x02:
        return payload  # expedited, size unspecified
    raise SdoAbortError(AbortCode.COMMAND_SPECIFIER, 0, 0, "segmented transfer not supported")


def decode_request(data: bytes) -> SdoFrame:
    """Decode a client request (server side). Raises SdoAbortError for what is not served."""
    if len(data) != 8:
        raise SdoAbortError(AbortCode.GENERAL, 0, 0, f"SDO frame of {len(data)} bytes, need 8")
    cmd, index, sub, payload = _HDR.unpack(data)
    ccs = cmd >> 5
    if ccs == 1:
        try:
            body = _data_of(cmd, payload)
        except SdoAbortError as exc:
            raise SdoAbortError(exc.code, index, sub, "segmented download not supported") from None
        return SdoFrame(SdoKind.DOWNLOAD, index, sub, body, size_indicated=bool(cmd & 0x01))
    if ccs == 2:
        return SdoFrame(SdoKind.UPLOAD, index, sub)
    if ccs == 4:
        return SdoFrame(SdoKind.ABORT, index, sub, abort_code=struct.unpack("<I", payload)[0])
    raise SdoAbortError(AbortCode.COMMAND_SPECIFIER, index, sub, f"command 0x{cmd:02X}")


def decode_response(data: bytes) -> SdoFrame:
    """Decode a server response (client side)."""
    if len(data) != 8:
        raise ValueError(f"SDO frame of {len(data)} bytes, need 8")
    cmd, index, sub, payload = _HDR.unpack(data)
    scs = cmd >> 5
    if scs == 3:
        return SdoFrame(SdoKind.DOWNLOAD_ACK, index, sub)
    if scs == 2:
        return SdoFrame(SdoKind.UPLOAD_DATA, index, sub, _data_of(cmd, payload))
    if scs == 4:
        return SdoFrame(SdoKind.ABORT, index, sub, abort_code=struct.unpack("<I", payload)[0])
    raise ValueError(f"unexpected SDO server command 0x{cmd:02X}")


class SdoServer:
    """Answers expedited SDO requests from an object dictionary. Pure: bytes in, bytes out."""

    def __init__(self, od: ObjectDictionary) -> None:
        self.od = od
        self.aborts = 0

    def handle(self, request: bytes) -> bytes | None:
        """The response to ``request``; None for a client abort (which needs no answer)."""
        index = sub = 0
        try:
            if len(request) >= 4:
                index, sub = struct.unpack_from("<HB", request, 1)
            frame = decode_request(request)
            if frame.kind is SdoKind.ABORT:
                return None
            if frame.kind is SdoKind.UPLOAD:
                return encode_upload_response(index, sub, self.od.read_bytes(index, sub))
            data = frame.data
            if not frame.size_indicated:  # e=1 s=0: the object defines the length
                data = data[: type_size(self.od.entry(index, sub).dtype)]
            self.od.write_bytes(index, sub, data)
            return encode_download_response(index, sub)
        except SdoAbortError as exc:
            self.aborts += 1
            return encode_abort(index, sub, int(exc.code))
