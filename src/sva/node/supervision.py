"""Heartbeat supervision: the heartbeat consumer (0x1016) wired to the rest of the device.

:class:`~sva.node.heartbeat.HeartbeatConsumer` only watches frames and times; this module
gives it its configuration from the object store, its frames from the dispatcher, and the
consequences CiA 301 asks for: a timeout raises EMCY 0x8130 (communication error, the node-ID
in the first manufacturer byte) and applies the error behaviour of 0x1029 sub 1; the EMCY
clears when every monitored producer is back.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from sva.node.emcy import EmcyProducer
from sva.node.heartbeat import HeartbeatConsumer
from sva.node.nmt import NmtSlave
from sva.node.objects import ObjectStore
from sva.node.od import Entry, Value
from sva.profile import Cia301, EmcyCode, ErrorBehaviour, ErrorRegister, NmtState

logger = logging.getLogger(__name__)

#: ``(can_id, handler)`` subscription and unsubscription at the frame dispatcher.
Subscription = Callable[[int, Callable[[int, bytes, float], None]], None]


class HeartbeatSupervision:
    """The consumer of the heartbeats listed in 0x1016 and what their loss does."""

    def __init__(
        self,
        store: ObjectStore,
        emcy: EmcyProducer,
        nmt: NmtSlave,
        clock: Callable[[], float],
        *,
        subscribe: Subscription,
        unsubscribe: Subscription,
    ) -> None:
        self._store = store
        self._emcy = emcy
        self._nmt = nmt
        self._clock = clock
        self._subscribe = subscribe
        self._unsubscribe = unsubscribe
        self.consumer = HeartbeatConsumer(self._on_timeout, self._on_back)
        store.add_check((Cia301.HEARTBEAT_CONSUMER,), self._check_entry)

    def forget(self) -> None:
        """Stop monitoring without touching subscriptions (the dispatcher was cleared)."""
        self.consumer.configure(())

    def configure(self) -> None:
        """Re-read 0x1016 and follow its producers' COB-IDs."""
        for cob in self.consumer.cob_ids:
            self._unsubscribe(cob, self._on_frame)
        self.consumer.configure(self._entries().values())
        for cob in self.consumer.cob_ids:
            self._subscribe(cob, self._on_frame)

    def process(self, now: float) -> None:
        self.consumer.process(now)

    def _entries(self) -> dict[int, int]:
        index = Cia301.HEARTBEAT_CONSUMER
        entries: dict[int, int] = {}
        for entry in self._store.dictionary.entries_in(range(index, index + 1)):
            if entry.subindex > 0:
                entries[entry.subindex] = int(self._store.value(index, entry.subindex))
        return entries

    def _check_entry(self, entry: Entry, value: Value) -> int | None:
        if entry.subindex == 0:
            return None
        return HeartbeatConsumer.check_entry(int(value), entry.subindex, self._entries())

    def _on_frame(self, can_id: int, data: bytes, timestamp: float) -> None:
        # The device clock, not the frame's timestamp: timeouts are judged in process(now).
        self.consumer.on_heartbeat(can_id, data, self._clock())

    def _on_timeout(self, node_id: int) -> None:
        now = self._clock()
        self._emcy.raise_error(
            EmcyCode.HEARTBEAT, ErrorRegister.COMMUNICATION, bytes([node_id]), now=now
        )
        behaviour_obj = Cia301.ERROR_BEHAVIOUR
        behaviour = int(self._store.value(behaviour_obj.index, behaviour_obj.subindex))
        if behaviour == ErrorBehaviour.PRE_OPERATIONAL and self._nmt.state == NmtState.OPERATIONAL:
            self._nmt.set_state(NmtState.PRE_OPERATIONAL)
        elif behaviour == ErrorBehaviour.STOPPED:
            self._nmt.set_state(NmtState.STOPPED)

    def _on_back(self, node_id: int) -> None:
        if not self.consumer.any_timed_out:
            self._emcy.clear_error(EmcyCode.HEARTBEAT, now=self._clock())
