"""SDO server: canopen's :class:`~canopen.LocalNode` server on the device's object store.

canopen's LocalNode stores whatever an SDO download carries once the length of a numeric
type matches; here every download goes through :meth:`ObjectStore.download` (access, length,
limits, protocol checks, application veto) and is stored only when all of them pass.
The server is also hardened against frames a master would never send (wrong DLC, a segment
without an initiate, a client abort with no transfer open) and is not served in STOPPED:
CiA 301 allows only NMT (and heartbeat) there, so requests are dropped without an answer.

A segmented download must carry what it announced: an announced size other than a fixed-size
object's own is refused at the initiate (0x06070012 too high / 0x06070013 too low), more or
less data than announced at the segment that shows it (0x06070010: the length of the service
parameter does not match). A segmented transfer (download or upload) whose client goes silent
is aborted with 0x05040000 once the SDO timeout passed since its last frame: by
:meth:`SdoService.process` (the device's timers, on the node's clock), or at the latest when
the next request arrives, so that a segment arriving after the timeout is never written.

Block upload and download (CiA 301 block transfer, with CRC) are served by
:mod:`sva.node.sdo_block`'s state machines; the same timer aborts a stalled block transfer
with 0x05040000. While a block download receives a sub-block, every frame is a segment (its
byte 0 a sequence number, not a command specifier) and is routed there before canopen's
dispatch, except 0x80, which is a client's abort.

This is the only module of the project that relies on canopen internals (canopen 2.4):
SdoServer's private transfer state (``_node``, ``_buffer``, ``_toggle``, ``_index``,
``_subindex``), the handlers :meth:`SdoServer.on_request` dispatches to by command specifier,
the write callback LocalNode registers for its own NMT slave (``_write_callbacks``), and
that a :class:`canopen.Network` built on a bus does not receive until it is connected.
``tests/node/test_canopen_contract.py`` checks each of these against the installed canopen,
so that an upgrade that breaks one fails there, by name.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable

import canopen
from canopen import LocalNode
from canopen.sdo import SdoServer
from canopen.sdo.constants import (
    EXPEDITED,
    INITIATE_BLOCK_TRANSFER,
    NO_MORE_DATA,
    REQUEST_ABORTED,
    REQUEST_BLOCK_DOWNLOAD,
    REQUEST_BLOCK_UPLOAD,
    REQUEST_SEGMENT_DOWNLOAD,
    REQUEST_SEGMENT_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_SEGMENT_DOWNLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
    TOGGLE_BIT,
)

from sva.node.errors import AbortCode, SdoAbort
from sva.node.objects import ObjectStore, Origin
from sva.node.od import Entry
from sva.node.sdo_block import MAX_BLOCK_DOWNLOAD_SIZE, BlockDownload, BlockUpload, Phase
from sva.profile import cob

logger = logging.getLogger(__name__)

#: Largest object a segmented download may carry (the longest object here is a string).
MAX_SEGMENTED_SIZE = 1024
#: Default SDO server timeout in seconds: a segmented transfer silent this long is aborted.
DEFAULT_SDO_TIMEOUT = 1.0
#: The client command specifier bits of byte 0.
_CCS_MASK = 0xE0


class DeviceSdoServer(SdoServer):
    """canopen's SDO server with well-defined answers to malformed requests."""

    def __init__(
        self,
        rx_cobid: int,
        tx_cobid: int,
        node: DeviceNode,
        clock: Callable[[], float],
        timeout: float = DEFAULT_SDO_TIMEOUT,
    ) -> None:
        if not timeout > 0:
            raise ValueError(f"SDO timeout must be > 0 s, not {timeout!r}")
        super().__init__(rx_cobid, tx_cobid, node)
        self._device_node = node
        self._clock = clock
        self._timeout = timeout
        self._buffer: bytearray | None = None
        self._downloading = False
        #: Size the open segmented download announced (None: not indicated).
        self._announced: int | None = None
        #: The open block transfer (None: none open).
        self._block: BlockUpload | BlockDownload | None = None
        #: When the open segmented or block transfer times out (None: no transfer open).
        self._deadline: float | None = None
        #: Transfers aborted with 0x05040000.
        self.timeouts = 0

    @property
    def transfer_open(self) -> bool:
        return self._buffer is not None or self._block is not None

    def reset(self) -> None:
        """Forget any transfer in progress (reset communication)."""
        self._buffer = None
        self._downloading = False
        self._toggle = 0
        self._announced = None
        self._deadline = None
        self._block = None

    def expire(self, now: float, *, answer: bool = True) -> bool:
        """End the open transfer if its timeout passed, with abort 0x05040000 if ``answer``;
        True if it did."""
        if self._deadline is None or now < self._deadline or not self.transfer_open:
            return False
        self.timeouts += 1
        logger.warning("SDO transfer of 0x%04X:%02X timed out", self._index or 0,
                       self._subindex or 0)
        if answer:
            self.abort(AbortCode.TIMEOUT)
        else:
            self.reset()
        return True

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 8:
            # CiA 301: SDO frames always have 8 data bytes; anything else is not an SDO.
            logger.debug("Dropping SDO request with DLC %d", len(data))
            return
        now = self._clock()
        segment = self._continues(data)
        # A late segment gets the timeout abort as its answer; any other request (a client
        # starting afresh) just finds the stale transfer gone: an abort sent then would be
        # taken for the answer to the new request.
        if self.expire(now, answer=segment) and segment:
            return
        block = self._block
        if (isinstance(block, BlockDownload) and block.phase is Phase.DOWNLOAD_SUB_BLOCK
                and data[0] != REQUEST_ABORTED):
            # A sub-block segment's byte 0 is its sequence number, not a command specifier.
            try:
                self._send_all(block.on_request(data))
            except SdoAbort as exc:
                self.abort(exc.code)
        else:
            super().on_request(can_id, data, timestamp)
        self._deadline = now + self._timeout if self.transfer_open else None

    def _continues(self, data: bytearray) -> bool:
        """Whether ``data`` goes on with an open transfer (rather than starting one)."""
        ccs = data[0] & _CCS_MASK
        if ccs in (REQUEST_SEGMENT_DOWNLOAD, REQUEST_SEGMENT_UPLOAD):
            return True
        if isinstance(self._block, BlockDownload):
            return self._block.phase is Phase.DOWNLOAD_SUB_BLOCK or (
                ccs == REQUEST_BLOCK_DOWNLOAD and data[0] & 0x01 != INITIATE_BLOCK_TRANSFER)
        if isinstance(self._block, BlockUpload):
            return ccs == REQUEST_BLOCK_UPLOAD and data[0] & 0x03 != INITIATE_BLOCK_TRANSFER
        return False

    def _send_all(self, frames: list[bytes]) -> None:
        for frame in frames:
            self.send_response(bytearray(frame))

    def abort(self, abort_code: int = AbortCode.GENERAL_ERROR) -> None:
        index = self._index if self._index is not None else 0
        subindex = self._subindex if self._subindex is not None else 0
        self.reset()
        data = struct.pack("<BHBL", RESPONSE_ABORTED, index, subindex, int(abort_code))
        self.send_response(data)

    def request_aborted(self, data: bytearray) -> None:
        super().request_aborted(data)
        self.reset()

    def init_upload(self, request: bytearray) -> None:
        self.reset()
        super().init_upload(request)

    def init_download(self, request: bytearray) -> None:
        self.reset()
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        self._index = index
        self._subindex = subindex
        announced: int | None = None
        if not command & EXPEDITED:
            # Check the target when the transfer opens, not after the last segment.
            entry = self._device_node.check_download_target(index, subindex)
            if command & SIZE_SPECIFIED:
                (announced,) = struct.unpack_from("<L", request, 4)
                _check_announced_size(entry.size, announced)
            self._downloading = True
        elif not command & SIZE_SPECIFIED:
            # Expedited, size not indicated: the object's own size applies (CiA 301).
            size = self._device_node.store.entry(index, subindex).size
            if size is not None and size <= 4:
                request = bytearray(request)
                request[0] = command | SIZE_SPECIFIED | ((4 - size) << 2)
        super().init_download(request)
        self._announced = announced

    def segmented_download(self, command: int, request: bytearray) -> None:
        if not self._downloading or self._buffer is None:
            raise SdoAbort(AbortCode.INVALID_COMMAND, "segment without an initiated download")
        if command & TOGGLE_BIT != self._toggle:
            raise SdoAbort(AbortCode.TOGGLE_BIT)
        last_byte = 8 - ((command >> 1) & 0x7)
        self._buffer.extend(request[1:last_byte])
        if len(self._buffer) > MAX_SEGMENTED_SIZE:
            raise SdoAbort(AbortCode.OUT_OF_MEMORY)
        announced, received = self._announced, len(self._buffer)
        last = bool(command & NO_MORE_DATA)
        if announced is not None and (received > announced or (last and received < announced)):
            raise SdoAbort(AbortCode.TYPE_MISMATCH, f"{received} bytes, {announced} announced")
        response = bytearray(8)
        response[0] = RESPONSE_SEGMENT_DOWNLOAD | self._toggle
        if last:
            data = bytes(self._buffer)
            self.reset()
            self._node.set_data(self._index, self._subindex, data, check_writable=True)
        else:
            self._toggle ^= TOGGLE_BIT
        self.send_response(response)

    def segmented_upload(self, command: int) -> None:
        if self._downloading or self._buffer is None:
            raise SdoAbort(AbortCode.INVALID_COMMAND, "segment without an initiated upload")
        super().segmented_upload(command)
        if not self._buffer:
            self._buffer = None

    def _initiate_block(self, data: bytearray, command_mask: int, kind: str) -> tuple[int, int]:
        """A block initiate request: (index, subindex); an abort names that object. Anything
        but an initiate, or an initiate while a block transfer is open, is refused."""
        _command, index, subindex = SDO_STRUCT.unpack_from(data)
        self._index, self._subindex = index, subindex
        if data[0] & command_mask != INITIATE_BLOCK_TRANSFER or self._block is not None:
            raise SdoAbort(AbortCode.INVALID_COMMAND, f"no block {kind} open")
        self.reset()  # (keeps _index / _subindex)
        return index, subindex

    def block_upload(self, data: bytearray) -> None:
        block = self._block
        if isinstance(block, BlockUpload):
            frames = block.on_request(data)
            if not frames:  # the client's end: the transfer is over, unanswered
                self.reset()
            self._send_all(frames)
            return
        index, subindex = self._initiate_block(data, 0x03, "upload")
        value = self._node.get_data(index, subindex, check_readable=True)
        upload = BlockUpload(data, value)
        self._block = upload
        self.send_response(bytearray(upload.initiate_response()))

    def block_download(self, data: bytearray) -> None:
        block = self._block
        if isinstance(block, BlockDownload):
            frames = block.on_request(data)
            if block.data is not None:
                self.reset()
                self._index, self._subindex = block.index, block.subindex
                self._node.set_data(block.index, block.subindex, block.data,
                                    check_writable=True)
            self._send_all(frames)
            return
        index, subindex = self._initiate_block(data, 0x01, "download")
        entry = self._device_node.check_download_target(index, subindex)
        download = BlockDownload(data, entry.size)
        if download.announced is not None:
            _check_announced_size(entry.size, download.announced, MAX_BLOCK_DOWNLOAD_SIZE)
        self._block = download
        self.send_response(bytearray(download.initiate_response()))


def _check_announced_size(
    size: int | None, announced: int, limit: int = MAX_SEGMENTED_SIZE
) -> None:
    """The size a segmented or block download announces, against the object's (None: a
    string or a domain) and the largest the transfer kind takes."""
    if size is not None and announced != size:
        code = AbortCode.LENGTH_TOO_HIGH if announced > size else AbortCode.LENGTH_TOO_LOW
        raise SdoAbort(code, f"{announced} bytes announced for a {size}-byte object")
    if announced > limit:
        raise SdoAbort(AbortCode.OUT_OF_MEMORY, f"{announced} bytes announced")


class DeviceNode(LocalNode):
    """A :class:`canopen.LocalNode` whose SDO server reads and writes an :class:`ObjectStore`.

    LocalNode's own NMT slave, heartbeat task and EMCY producer are not used: the device
    implements those services itself (see :mod:`sva.node.nmt` and friends).
    """

    def __init__(
        self,
        node_id: int,
        store: ObjectStore,
        clock: Callable[[], float],
        timeout: float = DEFAULT_SDO_TIMEOUT,
    ) -> None:
        super().__init__(node_id, store.dictionary.od)
        self.store = store
        # LocalNode registers its NmtSlave, which starts its own heartbeat on 0x1017 writes.
        self._write_callbacks.clear()
        self.server = DeviceSdoServer(
            cob.sdo_rx(node_id), cob.sdo_tx(node_id), self, clock, timeout
        )
        self.sdo = self.server

    def check_download_target(self, index: int, subindex: int) -> Entry:
        entry = self.store.entry(index, subindex)
        if not entry.writable:
            raise SdoAbort(AbortCode.WRITE_READ_ONLY, entry.name)
        return entry

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        if check_readable:
            return self.store.upload(index, subindex)
        return self.store.raw(index, subindex)

    def set_data(
        self, index: int, subindex: int, data: bytes, check_writable: bool = False
    ) -> None:
        if check_writable:
            self.store.download(index, subindex, bytes(data), Origin.SDO)
        else:
            entry = self.store.entry(index, subindex)
            self.store.set(index, subindex, entry.decode(bytes(data)), Origin.APPLICATION)


class SdoService:
    """The SDO server of the device, gated by the NMT state."""

    def __init__(
        self,
        node_id: int,
        store: ObjectStore,
        network: canopen.Network,
        is_served: Callable[[], bool],
        clock: Callable[[], float],
        timeout: float = DEFAULT_SDO_TIMEOUT,
    ) -> None:
        self.node = DeviceNode(node_id, store, clock, timeout)
        self.node.associate_network(network)
        self._server = self.node.server
        self._is_served = is_served
        self.rx_cobid = cob.sdo_rx(node_id)
        self.tx_cobid = cob.sdo_tx(node_id)
        #: Requests dropped because the node was STOPPED.
        self.dropped = 0

    def on_request(self, can_id: int, data: bytes, timestamp: float) -> None:
        if not self._is_served():
            self.dropped += 1
            logger.debug("SDO request dropped: node is STOPPED")
            return
        self._server.on_request(can_id, bytearray(data), timestamp)

    @property
    def timeouts(self) -> int:
        """Segmented transfers aborted because the client went silent."""
        return self._server.timeouts

    def process(self, now: float) -> None:
        """Abort a segmented transfer whose client went silent (the SDO timeout)."""
        if not self._is_served():
            # STOPPED: no SDO frame may go out, and the transfer cannot go on: drop it.
            self._server.reset()
            return
        self._server.expire(now)

    def reset(self) -> None:
        self._server.reset()
