"""SDO (CiA 301): the expedited request/response codec and a server over an object dictionary.

The client side (the master) uses expedited transfers (≤ 4 data bytes) only; the server
(:class:`SdoServer`, the drives) also serves segmented upload and download
(docs/design.md §11). Payloads are always 8 bytes.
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


@dataclass
class _Transfer:
    """A segmented transfer in progress: what it moves and the toggle bit it expects."""

    upload: bool
    index: int
    subindex: int
    data: bytearray
    size: int | None  # download: the size the client indicated (None: not indicated)
    toggle: int = 0
    offset: int = 0  # upload: bytes already sent


class SdoServer:
    """Answers SDO requests from an object dictionary. Pure: bytes in, bytes out.

    Expedited transfers (1..4 bytes) and segmented ones (CiA 301: any size, 7 bytes per
    segment, the toggle bit alternating from 0) in both directions; one transfer at a
    time, as CiA 301 allows one per server: a new initiate request drops a transfer in
    progress, a client abort ends it. An object longer than 4 bytes (the strings
    0x1008..0x100A) is uploaded segmented. Block transfers are refused with 0x05040001.
    Payloads are always 8 bytes.
    """

    def __init__(self, od: ObjectDictionary) -> None:
        self.od = od
        self.aborts = 0
        self._transfer: _Transfer | None = None

    def handle(self, request: bytes) -> bytes | None:
        """The response to ``request``; None for a client abort (which needs no answer)."""
        index = sub = 0
        try:
            if len(request) >= 4:
                index, sub = struct.unpack_from("<HB", request, 1)
            if len(request) != 8:
                raise SdoAbortError(
                    AbortCode.GENERAL, index, sub, f"SDO frame of {len(request)} bytes, need 8"
                )
            ccs = request[0] >> 5
            if ccs in (0, 3):  # a segment of the transfer in progress
                transfer = self._transfer
                if transfer is None or transfer.upload is not (ccs == 3):
                    self._transfer = None
                    raise SdoAbortError(AbortCode.COMMAND_SPECIFIER, index, sub, "no transfer")
                index, sub = transfer.index, transfer.subindex
                if (request[0] >> 4) & 1 != transfer.toggle:
                    self._transfer = None
                    raise SdoAbortError(AbortCode.TOGGLE_BIT, index, sub)
                if ccs == 3:
                    return self._upload_segment(transfer)
                return self._download_segment(transfer, request)
            self._transfer = None  # an initiate or an abort ends the transfer in progress
            if ccs == 4:
                return None
            if ccs == 2:
                data = self.od.read_bytes(index, sub)
                if len(data) <= 4 and data:
                    return encode_upload_response(index, sub, data)
                self._transfer = _Transfer(True, index, sub, bytearray(data), None)
                return _HDR.pack(0x41, index, sub, struct.pack("<I", len(data)))
            if ccs == 1 and not request[0] & 0x02:  # segmented download initiate
                self.od.writable(index, sub)
                size = struct.unpack_from("<I", request, 4)[0] if request[0] & 0x01 else None
                self._transfer = _Transfer(False, index, sub, bytearray(), size)
                return encode_download_response(index, sub)
            frame = decode_request(request)  # expedited download, or refused
            data = frame.data
            if not frame.size_indicated:  # e=1 s=0: the object defines the length
                data = data[: type_size(self.od.entry(index, sub).dtype)]
            self.od.write_bytes(index, sub, data)
            return encode_download_response(index, sub)
        except SdoAbortError as exc:
            self.aborts += 1
            return encode_abort(index, sub, int(exc.code))

    def _upload_segment(self, transfer: _Transfer) -> bytes:
        chunk = transfer.data[transfer.offset : transfer.offset + 7]
        transfer.offset += len(chunk)
        last = transfer.offset >= len(transfer.data)
        cmd = (transfer.toggle << 4) | ((7 - len(chunk)) << 1) | int(last)
        transfer.toggle ^= 1
        if last:
            self._transfer = None
        return bytes([cmd]) + bytes(chunk).ljust(7, b"\x00")

    def _download_segment(self, transfer: _Transfer, request: bytes) -> bytes:
        cmd = request[0]
        transfer.data += request[1 : 8 - ((cmd >> 1) & 0x07)]
        response = bytes([0x20 | (transfer.toggle << 4)]) + b"\x00" * 7
        transfer.toggle ^= 1
        if len(transfer.data) > max(transfer.size or 0, 64):
            self._transfer = None  # no object of this dictionary is that long
            raise SdoAbortError(AbortCode.LENGTH_TOO_HIGH, transfer.index, transfer.subindex)
        if not cmd & 0x01:
            return response
        self._transfer = None
        if transfer.size is not None and transfer.size != len(transfer.data):
            raise SdoAbortError(
                AbortCode.LENGTH_MISMATCH,
                transfer.index,
                transfer.subindex,
                f"{len(transfer.data)} bytes sent, {transfer.size} indicated",
            )
        self.od.write_bytes(transfer.index, transfer.subindex, bytes(transfer.data))
        return response
