"""SDO block transfer (CiA 301 7.2.4.3.9-7.2.4.3.16), server side, for :mod:`sva.node.sdo`.

canopen 2.4's server refuses block transfers; this module holds the server's state for one
block upload or block download and the frames it answers, so that
:class:`~sva.node.sdo.DeviceSdoServer` only routes requests here. Pure protocol: no bus, no
clock (the SDO timeout is the server's, one timer for every transfer kind), no object store
(the server passes the bytes in and stores what comes out).

Upload: initiate (client blksize 1..127, CRC wanted or not) -> the server's initiate answer
with the size -> the client's start -> sub-blocks of up to blksize segments of 7 bytes, each
acknowledged by the client with the last sequence number it received in order (the server
sends again what follows it) and the next blksize -> the server's end (unused bytes of the
last segment and the CRC) -> the client's end, unanswered.

Download: initiate (size indicated or not, CRC wanted or not) -> the server's answer with its
blksize -> sub-blocks from the client; the server keeps the segments that come in order,
ignores those after a gap and acknowledges the last in-order one, so that the client sends
the rest again -> the client's end (unused bytes and CRC) -> checks (size, CRC) -> the data
is stored by the caller and the server answers the end.

Sequence numbers outside 1..blksize are refused (0x05040003), block sizes outside 1..127
(0x05040002), a CRC that does not match (0x05040004), a request the current phase does not
expect (0x05040001).
"""

from __future__ import annotations

import enum
import struct

from canopen.sdo.constants import (
    BLOCK_SIZE_SPECIFIED,
    BLOCK_TRANSFER_RESPONSE,
    CRC_SUPPORTED,
    END_BLOCK_TRANSFER,
    INITIATE_BLOCK_TRANSFER,
    NO_MORE_BLOCKS,
    REQUEST_BLOCK_DOWNLOAD,
    REQUEST_BLOCK_UPLOAD,
    RESPONSE_BLOCK_DOWNLOAD,
    RESPONSE_BLOCK_UPLOAD,
    SDO_STRUCT,
    START_BLOCK_UPLOAD,
)

from sva.node.errors import AbortCode, SdoAbort

#: Largest number of segments per sub-block (CiA 301: blksize 1..127).
MAX_BLKSIZE = 127
#: The block size this server asks a downloading client for.
SERVER_BLKSIZE = MAX_BLKSIZE
#: Largest object a block download may carry; the upload side has no limit of its own.
MAX_BLOCK_DOWNLOAD_SIZE = 4096
_SEGMENT = 7
#: A request as the server gets it (canopen passes a bytearray).
Frame = bytes | bytearray
#: x^16 + x^12 + x^5 + 1, written by its terms (a hex literal would read as an OD index).
_CRC_POLY = (1 << 12) | (1 << 5) | 1
_CRC_TOP = 1 << 15
_CS_MASK = 0x03
_CCS_MASK = 0xE0


def crc16_ccitt(data: bytes, crc: int = 0) -> int:
    """CRC-16-CCITT as CiA 301 uses it for block transfers: poly 0x1021, init 0, no
    reflection, no final XOR (also known as XMODEM). ``crc`` continues a running value."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC_POLY) if crc & _CRC_TOP else crc << 1
            crc &= 0xFFFF
    return crc


def _check_blksize(blksize: int) -> int:
    if not 1 <= blksize <= MAX_BLKSIZE:
        raise SdoAbort(AbortCode.INVALID_BLOCK_SIZE, f"block size {blksize}")
    return blksize


class Phase(enum.Enum):
    UPLOAD_INITIATED = "upload initiated"  # answered the initiate, waiting for the start
    UPLOAD_SUB_BLOCK = "upload sub-block"  # sent a sub-block, waiting for its ack
    UPLOAD_END = "upload end"  # sent the end, waiting for the client's end
    DOWNLOAD_SUB_BLOCK = "download sub-block"  # receiving segments
    DOWNLOAD_END = "download end"  # all segments in, waiting for the client's end


class BlockUpload:
    """The server's side of one block upload of ``data``."""

    def __init__(self, request: Frame, data: bytes) -> None:
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        self.index, self.subindex = index, subindex
        self._blksize = _check_blksize(request[4])
        self._crc = bool(command & CRC_SUPPORTED)
        self._data = bytes(data)
        self._acked = 0  # bytes the client acknowledged
        self._sent = 0  # segments of the current sub-block sent
        self.phase = Phase.UPLOAD_INITIATED

    def initiate_response(self) -> bytes:
        command = RESPONSE_BLOCK_UPLOAD | BLOCK_SIZE_SPECIFIED | INITIATE_BLOCK_TRANSFER
        if self._crc:
            command |= CRC_SUPPORTED
        return SDO_STRUCT.pack(command, self.index, self.subindex) + struct.pack(
            "<L", len(self._data))

    def on_request(self, request: Frame) -> list[bytes]:
        """The frames to send for ``request``; empty once the transfer is over."""
        command = request[0]
        if command & _CCS_MASK != REQUEST_BLOCK_UPLOAD:
            raise SdoAbort(AbortCode.INVALID_COMMAND, f"0x{command:02X} in a block upload")
        cs = command & _CS_MASK
        if cs == START_BLOCK_UPLOAD and self.phase is Phase.UPLOAD_INITIATED:
            return self._sub_block()
        if cs == BLOCK_TRANSFER_RESPONSE and self.phase is Phase.UPLOAD_SUB_BLOCK:
            return self._on_ack(request[1], request[2])
        if cs == END_BLOCK_TRANSFER and self.phase is Phase.UPLOAD_END:
            return []
        raise SdoAbort(AbortCode.INVALID_COMMAND, f"0x{command:02X} in {self.phase.value}")

    @property
    def done(self) -> bool:
        return self._acked >= len(self._data)

    def _sub_block(self) -> list[bytes]:
        frames = []
        pos = self._acked
        for seqno in range(1, self._blksize + 1):
            chunk = self._data[pos:pos + _SEGMENT]
            pos += len(chunk)
            last = pos >= len(self._data)
            frames.append(bytes([seqno | (NO_MORE_BLOCKS if last else 0)])
                          + chunk.ljust(_SEGMENT, b"\0"))
            if last:
                break
        self._sent = len(frames)
        self.phase = Phase.UPLOAD_SUB_BLOCK
        return frames

    def _on_ack(self, ackseq: int, blksize: int) -> list[bytes]:
        if ackseq > self._sent:
            raise SdoAbort(AbortCode.INVALID_SEQUENCE,
                           f"ackseq {ackseq} of {self._sent} segments sent")
        self._blksize = _check_blksize(blksize)
        self._acked = min(len(self._data), self._acked + ackseq * _SEGMENT)
        if not self.done:
            # What follows the last acknowledged segment goes again (CiA 301).
            return self._sub_block()
        self.phase = Phase.UPLOAD_END
        unused = (-len(self._data)) % _SEGMENT if self._data else _SEGMENT
        command = RESPONSE_BLOCK_UPLOAD | (unused << 2) | END_BLOCK_TRANSFER
        crc = crc16_ccitt(self._data) if self._crc else 0
        return [struct.pack("<BH", command, crc) + bytes(5)]


class BlockDownload:
    """The server's side of one block download; :attr:`data` once the client's end passed."""

    def __init__(self, request: Frame, size_limit: int | None) -> None:
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        self.index, self.subindex = index, subindex
        self._crc = bool(command & CRC_SUPPORTED)
        self.announced: int | None = None
        if command & BLOCK_SIZE_SPECIFIED:
            (self.announced,) = struct.unpack_from("<L", request, 4)
        self._limit = size_limit
        self._buffer = bytearray()
        self._last_good = 0  # last sequence number received in order in this sub-block
        self._blksize = SERVER_BLKSIZE
        self.phase = Phase.DOWNLOAD_SUB_BLOCK
        self.data: bytes | None = None

    def initiate_response(self) -> bytes:
        command = RESPONSE_BLOCK_DOWNLOAD | INITIATE_BLOCK_TRANSFER
        if self._crc:
            command |= CRC_SUPPORTED
        return SDO_STRUCT.pack(command, self.index, self.subindex) + bytes(
            [self._blksize, 0, 0, 0])

    def on_request(self, request: Frame) -> list[bytes]:
        """The frames to send for ``request`` (a segment or the end)."""
        if self.phase is Phase.DOWNLOAD_SUB_BLOCK:
            return self._on_segment(request)
        command = request[0]
        if command & _CCS_MASK != REQUEST_BLOCK_DOWNLOAD or command & _CS_MASK != (
                END_BLOCK_TRANSFER):
            raise SdoAbort(AbortCode.INVALID_COMMAND, f"0x{command:02X} in {self.phase.value}")
        return self._on_end(request)

    def _on_segment(self, request: Frame) -> list[bytes]:
        seqno, last = request[0] & 0x7F, bool(request[0] & NO_MORE_BLOCKS)
        if not 1 <= seqno <= self._blksize:
            raise SdoAbort(AbortCode.INVALID_SEQUENCE, f"sequence number {seqno}")
        if seqno == self._last_good + 1:
            self._last_good = seqno
            self._buffer.extend(request[1:8])
            limit = self._limit if self._limit is not None else MAX_BLOCK_DOWNLOAD_SIZE
            if len(self._buffer) > limit + _SEGMENT:
                raise SdoAbort(AbortCode.OUT_OF_MEMORY, f"{len(self._buffer)} bytes")
        elif not last and seqno != self._blksize:
            return []  # after a gap: ignored, the ack asks for it again
        if not (last or seqno == self._blksize):
            return []
        ackseq = self._last_good
        if last and ackseq == seqno:
            self.phase = Phase.DOWNLOAD_END
        self._last_good = 0
        command = RESPONSE_BLOCK_DOWNLOAD | BLOCK_TRANSFER_RESPONSE
        return [bytes([command, ackseq, self._blksize]) + bytes(5)]

    def _on_end(self, request: Frame) -> list[bytes]:
        unused = (request[0] >> 2) & 0x7
        (client_crc,) = struct.unpack_from("<H", request, 1)
        data = bytes(self._buffer[:len(self._buffer) - unused])
        if self.announced is not None and len(data) != self.announced:
            raise SdoAbort(AbortCode.TYPE_MISMATCH,
                           f"{len(data)} bytes, {self.announced} announced")
        if self._crc and crc16_ccitt(data) != client_crc:
            raise SdoAbort(AbortCode.CRC_ERROR, f"CRC 0x{client_crc:04X}")
        self.data = data
        command = RESPONSE_BLOCK_DOWNLOAD | END_BLOCK_TRANSFER
        return [bytes([command]) + bytes(7)]
