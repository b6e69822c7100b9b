"""SDO (CiA 301): the expedited request/response codec and a server over an object dictionary.

The client side (the master) uses expedited transfers (≤ 4 data bytes) only; the server
(:class:`SdoServer`, the drives) also serves segmented and block upload and download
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


BLOCK_SIZE = 127  # segments per block the server asks for (the CiA 301 maximum)


@dataclass
class _Transfer:
    """A segmented or block transfer in progress: what it moves and where it stands."""

    upload: bool
    index: int
    subindex: int
    data: bytearray
    size: int | None  # download: the size the client indicated (None: not indicated)
    toggle: int = 0  # segmented: the toggle bit expected next
    offset: int = 0  # upload: bytes sent (segmented) / start of the current block (block)
    block: bool = False
    blksize: int = BLOCK_SIZE  # block: segments per block
    seq: int = 0  # block download: the last sequence number received in order
    ended: bool = False  # block: the last segment is in (download) / acknowledged (upload)


class SdoServer:
    """Answers SDO requests from an object dictionary. Pure: bytes in, bytes out.

    Expedited transfers (1..4 bytes), segmented ones (CiA 301: 7 bytes per segment, the
    toggle bit alternating from 0) and block ones (up to 127 segments of 7 bytes per
    block, each block acknowledged; the server computes no CRC and says so) in both
    directions; one transfer at a time, as CiA 301 allows one per server: a new initiate
    request drops a transfer in progress, a client abort ends it. An object longer than
    4 bytes (the strings 0x1008..0x100A) is uploaded segmented unless the client asks
    for a block upload. Payloads are always 8 bytes.
    """

    def __init__(self, od: ObjectDictionary) -> None:
        self.od = od
        self.aborts = 0
        self._transfer: _Transfer | None = None

    def handle(self, request: bytes) -> bytes | None:
        """The one response to ``request`` (None for none); a block upload answers some
        requests with several frames: :meth:`respond` returns them all."""
        out = self.respond(request)
        return out[0] if out else None

    def respond(self, request: bytes) -> list[bytes]:
        """The frames that answer ``request``, in order (none for a client abort)."""
        index = sub = 0
        transfer = self._transfer
        try:
            if request[:1] == b"\x80":  # a client abort, whatever is in progress (even a
                self._transfer = None  # block download, whose segments start 0x01..0xFF)
                return []
            block_download = transfer is not None and transfer.block and not transfer.upload
            if block_download and transfer is not None and not transfer.ended:
                # until its last segment every frame is a segment (seqno, c bit)
                index, sub = transfer.index, transfer.subindex
                return self._block_download_segment(transfer, request)
            if len(request) >= 4:
                index, sub = struct.unpack_from("<HB", request, 1)
            if len(request) != 8:
                raise SdoAbortError(
                    AbortCode.GENERAL, index, sub, f"SDO frame of {len(request)} bytes, need 8"
                )
            ccs = request[0] >> 5
            if ccs == 4:  # an abort
                self._transfer = None
                return []
            # the block sub-command: bits 0..1 for an upload client, bit 0 for a download one
            block_cs = request[0] & (0x03 if ccs == 5 else 0x01)
            if transfer is not None and transfer.block and ccs in (5, 6) and block_cs:
                index, sub = transfer.index, transfer.subindex
                return self._block_step(transfer, request, ccs, block_cs)
            if ccs in (0, 3):  # a segment of the transfer in progress
                if transfer is None or transfer.block or transfer.upload is not (ccs == 3):
                    self._transfer = None
                    raise SdoAbortError(AbortCode.COMMAND_SPECIFIER, index, sub, "no transfer")
                index, sub = transfer.index, transfer.subindex
                if (request[0] >> 4) & 1 != transfer.toggle:
                    self._transfer = None
                    raise SdoAbortError(AbortCode.TOGGLE_BIT, index, sub)
                if ccs == 3:
                    return [self._upload_segment(transfer)]
                return [self._download_segment(transfer, request)]
            self._transfer = None  # an initiate ends the transfer in progress
            return [self._initiate(request, ccs, index, sub)]
        except SdoAbortError as exc:
            self._transfer = None
            self.aborts += 1
            return [encode_abort(index, sub, int(exc.code))]

    def _initiate(self, request: bytes, ccs: int, index: int, sub: int) -> bytes:
        cmd = request[0]
        if ccs == 2:
            data = self.od.read_bytes(index, sub)
            if len(data) <= 4 and data:
                return encode_upload_response(index, sub, data)
            self._transfer = _Transfer(True, index, sub, bytearray(data), None)
            return _HDR.pack(0x41, index, sub, struct.pack("<I", len(data)))
        if ccs == 1 and not cmd & 0x02:  # segmented download initiate
            self.od.writable(index, sub)
            size = struct.unpack_from("<I", request, 4)[0] if cmd & 0x01 else None
            self._transfer = _Transfer(False, index, sub, bytearray(), size)
            return encode_download_response(index, sub)
        if ccs == 5 and cmd & 0x03 == 0:  # block upload initiate: blksize, pst
            blksize = request[4]
            if not 1 <= blksize <= BLOCK_SIZE:
                raise SdoAbortError(AbortCode.BLOCK_SIZE, index, sub, f"{blksize} segments")
            text = bytearray(self.od.read_bytes(index, sub))
            self._transfer = _Transfer(True, index, sub, text, None, block=True, blksize=blksize)
            return _HDR.pack(0xC2, index, sub, struct.pack("<I", len(text)))  # s=1, no CRC
        if ccs == 6 and cmd & 0x01 == 0:  # block download initiate
            self.od.writable(index, sub)
            size = struct.unpack_from("<I", request, 4)[0] if cmd & 0x02 else None
            self._transfer = _Transfer(False, index, sub, bytearray(), size, block=True)
            return _HDR.pack(0xA0, index, sub, bytes((BLOCK_SIZE, 0, 0, 0)))  # no CRC
        frame = decode_request(request)  # expedited download, or refused
        data = frame.data
        if not frame.size_indicated:  # e=1 s=0: the object defines the length
            data = data[: type_size(self.od.entry(index, sub).dtype)]
        self.od.write_bytes(index, sub, data)
        return encode_download_response(index, sub)

    def _block_step(self, transfer: _Transfer, request: bytes, ccs: int, cs: int) -> list[bytes]:
        """A block sub-command: upload start (3), upload ack (2), the ends (1)."""
        if transfer.upload and ccs == 5 and cs == 3 and not transfer.seq:
            transfer.seq = 1  # started
            return self._upload_block(transfer)
        if transfer.upload and ccs == 5 and cs == 2 and transfer.seq and not transfer.ended:
            transfer.offset += 7 * request[1]  # acknowledged up to ackseq: resend after it
            if not 1 <= request[2] <= BLOCK_SIZE:
                raise SdoAbortError(AbortCode.BLOCK_SIZE, transfer.index, transfer.subindex)
            transfer.blksize = request[2]
            if transfer.offset < len(transfer.data):
                return self._upload_block(transfer)
            transfer.ended = True
            unused = (-len(transfer.data)) % 7 if transfer.data else 7
            return [bytes((0xC1 | (unused << 2),)) + bytes(7)]  # end, CRC 0 (not supported)
        if transfer.upload and ccs == 5 and cs == 1 and transfer.ended:
            self._transfer = None
            return []
        if not transfer.upload and ccs == 6 and cs == 1 and transfer.ended:
            self._transfer = None
            unused = (request[0] >> 2) & 0x07
            data = bytes(transfer.data[: len(transfer.data) - unused])
            if transfer.size is not None and transfer.size != len(data):
                raise SdoAbortError(
                    AbortCode.LENGTH_MISMATCH,
                    transfer.index,
                    transfer.subindex,
                    f"{len(data)} bytes sent, {transfer.size} indicated",
                )
            self.od.write_bytes(transfer.index, transfer.subindex, data)
            return [bytes((0xA1,)) + bytes(7)]
        raise SdoAbortError(AbortCode.COMMAND_SPECIFIER, transfer.index, transfer.subindex)

    def _upload_block(self, transfer: _Transfer) -> list[bytes]:
        """The segments of one block from ``offset`` on, the last one flagged (c bit)."""
        out = []
        data, start = transfer.data, transfer.offset
        for seq in range(1, transfer.blksize + 1):
            chunk = data[start + 7 * (seq - 1) : start + 7 * seq]
            last = start + 7 * seq >= len(data)
            out.append(bytes(((0x80 if last else 0) | seq,)) + bytes(chunk).ljust(7, b"\x00"))
            if last:
                break
        return out

    def _block_download_segment(self, transfer: _Transfer, request: bytes) -> list[bytes]:
        """One segment of a block download; the block's ack after its last segment. A
        segment out of sequence is dropped, and the ack names the last one in order."""
        if len(request) != 8:
            raise SdoAbortError(AbortCode.GENERAL, transfer.index, transfer.subindex)
        seqno, last = request[0] & 0x7F, bool(request[0] & 0x80)
        if seqno == transfer.seq + 1:
            transfer.seq = seqno
            transfer.data += request[1:8]
            if len(transfer.data) > max(transfer.size or 0, 64) + 7:
                raise SdoAbortError(AbortCode.LENGTH_TOO_HIGH, transfer.index, transfer.subindex)
            transfer.ended = last
            if not last and seqno < BLOCK_SIZE:
                return []
        elif not last and seqno != BLOCK_SIZE:
            return []  # out of sequence: dropped, the block's end gets the ack
        ack = bytes((0xA2, transfer.seq, BLOCK_SIZE)) + bytes(5)
        transfer.seq = 0
        return [ack]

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
