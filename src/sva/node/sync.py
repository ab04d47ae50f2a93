"""SYNC consumer (CiA 301): COB-ID from 0x1005.

This device only consumes SYNC; a write setting bit 30 ("device generates SYNC") or bit 29
(29-bit CAN-ID), or naming a CAN-ID CiA 301 restricts (NMT 0x000, 0x001-0x07F, SDO and
heartbeat ranges, LSS ...: :func:`sva.node.pdo.is_restricted_can_id`) is refused with
0x06090030. Bit 31 is "do not care" for SYNC in CiA 301: a consumer listens whatever it is, so
the restriction applies whatever bit 31 says.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection

from sva.node.errors import AbortCode
from sva.node.pdo import is_restricted_can_id
from sva.profile import cob

logger = logging.getLogger(__name__)

#: Called for each SYNC: ``(counter or None, now)``.
SyncHandler = Callable[["int | None", float], None]


def check_cob_id(value: int, taken: Collection[int] = ()) -> int | None:
    """Validate a write of 0x1005; ``taken``: the CAN-IDs of the valid PDOs (one CAN-ID, one
    service: 0x06040043)."""
    if value & (cob.COB_ID_SYNC_GENERATE | cob.COB_ID_EXTENDED) or value & cob.EXTENDED_ID_BITS:
        return AbortCode.INVALID_VALUE
    if is_restricted_can_id(value & cob.CAN_ID_MASK):
        return AbortCode.INVALID_VALUE
    if value & cob.CAN_ID_MASK in taken:
        return AbortCode.PARAMETER_INCOMPATIBLE
    return None


class SyncConsumer:
    def __init__(self, on_sync: SyncHandler, clock: Callable[[], float]) -> None:
        self._on_sync = on_sync
        self._clock = clock
        self.cob_id = cob.SYNC
        #: SYNC frames with a DLC other than 0 or 1.
        self.bad_length = 0
        self.received = 0

    def configure(self, value: int) -> None:
        self.cob_id = value & cob.CAN_ID_MASK

    def on_message(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) > 1:
            self.bad_length += 1
            logger.debug("Ignoring SYNC with DLC %d", len(data))
            return
        self.received += 1
        counter = data[0] if data else None
        self._on_sync(counter, self._clock())
