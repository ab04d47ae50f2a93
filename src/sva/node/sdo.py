"""SDO server: canopen's :class:`~canopen.LocalNode` server on the device's object store.

canopen's LocalNode stores whatever an SDO download carries once the length of a numeric
type matches; here every download goes through :meth:`ObjectStore.download` (access, length,
limits, protocol checks, application veto) and is stored only when all of them pass.
The server is also hardened against frames a master would never send (wrong DLC, a segment
without an initiate, a client abort with no transfer open) and is not served in STOPPED:
CiA 301 allows only NMT (and heartbeat) there, so requests are dropped without an answer.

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
    NO_MORE_DATA,
    RESPONSE_ABORTED,
    RESPONSE_SEGMENT_DOWNLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
    TOGGLE_BIT,
)

from sva.node.errors import AbortCode, SdoAbort
from sva.node.objects import ObjectStore, Origin
from sva.profile import cob

logger = logging.getLogger(__name__)

#: Largest object a segmented download may carry (the longest object here is a string).
MAX_SEGMENTED_SIZE = 1024


class DeviceSdoServer(SdoServer):
    """canopen's SDO server with well-defined answers to malformed requests."""

    def __init__(self, rx_cobid: int, tx_cobid: int, node: DeviceNode) -> None:
        super().__init__(rx_cobid, tx_cobid, node)
        self._device_node = node
        self._buffer: bytearray | None = None
        self._downloading = False

    def reset(self) -> None:
        """Forget any transfer in progress (reset communication)."""
        self._buffer = None
        self._downloading = False
        self._toggle = 0

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 8:
            # CiA 301: SDO frames always have 8 data bytes; anything else is not an SDO.
            logger.debug("Dropping SDO request with DLC %d", len(data))
            return
        super().on_request(can_id, data, timestamp)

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
        if not command & EXPEDITED:
            # Check the target when the transfer opens, not after the last segment.
            self._device_node.check_download_target(index, subindex)
            self._downloading = True
        elif not command & SIZE_SPECIFIED:
            # Expedited, size not indicated: the object's own size applies (CiA 301).
            size = self._device_node.store.entry(index, subindex).size
            if size is not None and size <= 4:
                request = bytearray(request)
                request[0] = command | SIZE_SPECIFIED | ((4 - size) << 2)
        super().init_download(request)

    def segmented_download(self, command: int, request: bytearray) -> None:
        if not self._downloading or self._buffer is None:
            raise SdoAbort(AbortCode.INVALID_COMMAND, "segment without an initiated download")
        if command & TOGGLE_BIT != self._toggle:
            raise SdoAbort(AbortCode.TOGGLE_BIT)
        last_byte = 8 - ((command >> 1) & 0x7)
        self._buffer.extend(request[1:last_byte])
        if len(self._buffer) > MAX_SEGMENTED_SIZE:
            raise SdoAbort(AbortCode.OUT_OF_MEMORY)
        response = bytearray(8)
        response[0] = RESPONSE_SEGMENT_DOWNLOAD | self._toggle
        if command & NO_MORE_DATA:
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

    def block_upload(self, data: bytearray) -> None:
        # canopen falls back to a plain upload answer, which a block client cannot parse.
        _command, index, subindex = SDO_STRUCT.unpack_from(data)
        self._index = index
        self._subindex = subindex
        raise SdoAbort(AbortCode.INVALID_COMMAND, "block upload not supported")


class DeviceNode(LocalNode):
    """A :class:`canopen.LocalNode` whose SDO server reads and writes an :class:`ObjectStore`.

    LocalNode's own NMT slave, heartbeat task and EMCY producer are not used: the device
    implements those services itself (see :mod:`sva.node.nmt` and friends).
    """

    def __init__(self, node_id: int, store: ObjectStore) -> None:
        super().__init__(node_id, store.dictionary.od)
        self.store = store
        # LocalNode registers its NmtSlave, which starts its own heartbeat on 0x1017 writes.
        self._write_callbacks.clear()
        self.server = DeviceSdoServer(cob.sdo_rx(node_id), cob.sdo_tx(node_id), self)
        self.sdo = self.server

    def check_download_target(self, index: int, subindex: int) -> None:
        entry = self.store.entry(index, subindex)
        if not entry.writable:
            raise SdoAbort(AbortCode.WRITE_READ_ONLY, entry.name)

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
    ) -> None:
        self.node = DeviceNode(node_id, store)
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

    def reset(self) -> None:
        self._server.reset()
