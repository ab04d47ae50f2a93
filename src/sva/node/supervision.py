"""Heartbeat supervision: the heartbeat consumer (0x1016) wired to the rest of the device.

:class:`~sva.node.heartbeat.HeartbeatConsumer` only watches frames and times; this module
gives it its configuration from the object store, its frames from the dispatcher, and the
consequences CiA 301 asks for: a timeout raises EMCY 0x8130 (communication error, the node-ID
in the first manufacturer byte) and applies the error behaviour of 0x1029 sub 1; the EMCY
clears when every monitored producer is back.

Besides the producers of 0x1016 it watches the master configured in 0x2500 (sub 1 node-ID,
sub 2 time): that consumer is armed from power-on (and from reset communication or a new
configuration), not from the master's first heartbeat, so a master that never appears counts
as lost after its time. The master's state and its losses are published in 0x2500 subs 4-5,
and a loss is told to the listeners of :meth:`HeartbeatSupervision.add_loss_listener`: the
application applies its reaction (0x2500 sub 3, see
:mod:`sva.node.app` and docs/master-supervision.md). The EMCY of a master loss carries, in its
second manufacturer byte, 0x80 + the configured reaction.

A boot-up from a monitored producer that was active (it reset) raises the same EMCY 0x8130
("remote reset", as CANopenNode does) with 0x40 in the second manufacturer byte; 0x1029 does
not apply (the producer is alive). Timeouts are measured from each heartbeat's receive
timestamp and held back while the receive thread is behind (:mod:`sva.node.heartbeat`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from sva.node.emcy import EmcyProducer
from sva.node.errors import AbortCode
from sva.node.heartbeat import HeartbeatConsumer, ReceiveWatch, frame_receive_time
from sva.node.nmt import NmtSlave
from sva.node.objects import ObjectStore, Origin
from sva.node.od import Entry, Value
from sva.profile import (
    Cia301,
    EmcyCode,
    ErrorBehaviour,
    ErrorRegister,
    MasterState,
    NmtState,
    Sva,
)

logger = logging.getLogger(__name__)

#: ``(can_id, handler)`` subscription and unsubscription at the frame dispatcher.
Subscription = Callable[[int, Callable[[int, bytes, float], None]], None]
#: Second manufacturer byte of the EMCY of a master loss: this flag + the reaction.
MASTER_FLAG = 0x80
#: Second manufacturer byte of the EMCY of a monitored producer's boot-up (remote reset).
REMOTE_RESET_FLAG = 0x40
#: The objects that configure the master consumer (a write re-reads them).
_MASTER_CONFIG = frozenset({Sva.MASTER_NODE_ID.key, Sva.MASTER_HEARTBEAT_MS.key})


class HeartbeatSupervision:
    """The consumer of the heartbeats listed in 0x1016 and of the master's, and what their
    loss does."""

    def __init__(
        self,
        store: ObjectStore,
        emcy: EmcyProducer,
        nmt: NmtSlave,
        clock: Callable[[], float],
        *,
        subscribe: Subscription,
        unsubscribe: Subscription,
        receive: ReceiveWatch | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self._store = store
        self._emcy = emcy
        self._nmt = nmt
        self._clock = clock
        self._subscribe = subscribe
        self._unsubscribe = unsubscribe
        self._master = 0  # node-ID of the armed master consumer, 0 = none
        self._loss_listeners: list[Callable[[int], None]] = []
        #: The receive thread's watch (None: frames are fed to the device, always current).
        self.receive = receive
        self._wall = wall
        self.consumer = HeartbeatConsumer(self._on_timeout, self._on_back, self._on_remote_reset)
        store.add_check((Cia301.HEARTBEAT_CONSUMER,), self._check_entry)
        store.add_check((Sva.MASTER_NODE_ID.index,), self._check_master)
        store.add_observer(self._on_written)
        # Reset communication, reset node and stop pass through INITIALISING: monitoring (the
        # master's included) starts afresh from the configuration that follows.
        nmt.add_listener(self._on_nmt_state)

    @property
    def master_node_id(self) -> int:
        """The master being watched (0 = no master consumer configured)."""
        return self._master

    def add_loss_listener(self, listener: Callable[[int], None]) -> None:
        """``listener(master_node_id)`` each time the master consumer times out (after 0x2500
        sub 4-5 show it), on the thread that runs :meth:`process`."""
        self._loss_listeners.append(listener)

    def forget(self) -> None:
        """Stop monitoring without touching subscriptions (the dispatcher was cleared)."""
        self.consumer.configure(())

    def configure(self) -> None:
        """Re-read 0x1016 and 0x2500 and follow their producers' COB-IDs."""
        had_timeout = self.consumer.any_in_error
        for cob in self.consumer.cob_ids:
            self._unsubscribe(cob, self._on_frame)
        node_id = int(self._store.value(*Sva.MASTER_NODE_ID.key))
        time_ms = int(self._store.value(*Sva.MASTER_HEARTBEAT_MS.key))
        self._master = node_id if node_id and time_ms else 0
        self.consumer.configure(self._entries().values(),
                                armed=(node_id, time_ms) if self._master else None,
                                now=self._clock())
        for cob in self.consumer.cob_ids:
            self._subscribe(cob, self._on_frame)
        if had_timeout and not self.consumer.any_in_error:
            # The producers that had timed out are no longer monitored.
            self._emcy.clear_error(EmcyCode.HEARTBEAT, now=self._clock())
        self._publish_master_state()

    def process(self, now: float) -> None:
        receive = self.receive
        deferred = self.consumer.deferred
        self.consumer.process(now, receive_current=receive is None or receive.current())
        if receive is not None and self.consumer.deferred != deferred:
            receive.wait_for_catch_up()  # judged again when the receive thread caught up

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

    def _check_master(self, entry: Entry, value: Value) -> int | None:
        if (entry.index, entry.subindex) == Sva.MASTER_NODE_ID.key and \
                int(value) == self._nmt.node_id:
            return AbortCode.INVALID_VALUE  # a node cannot be its own master
        return None

    def _on_written(self, index: int, subindex: int, value: Value, origin: Origin) -> None:
        if (index, subindex) in _MASTER_CONFIG:
            self.configure()

    def _on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        # Entered once per reset (boot() then finds the state already INITIALISING), before
        # the services are configured again.
        if new == NmtState.INITIALISING:
            for cob in self.consumer.cob_ids:
                self._unsubscribe(cob, self._on_frame)
            self.forget()

    def _on_frame(self, can_id: int, data: bytes, timestamp: float) -> None:
        # When the bus received the frame, on the device clock: not when it was handed over.
        received_at = frame_receive_time(timestamp, self._clock(), self._wall())
        self.consumer.on_heartbeat(can_id, data, received_at)
        if self._master:
            self._publish_master_state()

    def _on_timeout(self, node_id: int) -> None:
        now = self._clock()
        detail = bytes([node_id])
        if node_id == self._master:
            reaction = int(self._store.value(*Sva.MASTER_LOSS_REACTION.key))
            detail += bytes([MASTER_FLAG | reaction])
            losses = int(self._store.value(*Sva.MASTER_LOSSES.key))
            self._store.set(*Sva.MASTER_LOSSES.key, (losses + 1) & 0xFFFF, Origin.DEVICE)
            self._publish_master_state()
            logger.warning("Master (node %d) lost: reaction %d", node_id, reaction)
            for listener in list(self._loss_listeners):
                try:
                    listener(node_id)
                except Exception:  # the EMCY and 0x1029 below must follow all the same
                    logger.exception("Master loss listener failed")
        self._emcy.raise_error(EmcyCode.HEARTBEAT, ErrorRegister.COMMUNICATION, detail, now=now)
        behaviour_obj = Cia301.ERROR_BEHAVIOUR
        behaviour = int(self._store.value(behaviour_obj.index, behaviour_obj.subindex))
        if behaviour == ErrorBehaviour.PRE_OPERATIONAL and self._nmt.state == NmtState.OPERATIONAL:
            self._nmt.set_state(NmtState.PRE_OPERATIONAL)
        elif behaviour == ErrorBehaviour.STOPPED:
            self._nmt.set_state(NmtState.STOPPED)

    def _on_back(self, node_id: int) -> None:
        if node_id == self._master:
            logger.info("Master (node %d) is back", node_id)
            self._publish_master_state()
        if not self.consumer.any_in_error:
            self._emcy.clear_error(EmcyCode.HEARTBEAT, now=self._clock())

    def _on_remote_reset(self, node_id: int) -> None:
        self._emcy.raise_error(EmcyCode.HEARTBEAT, ErrorRegister.COMMUNICATION,
                               bytes([node_id, REMOTE_RESET_FLAG]), now=self._clock())

    def _publish_master_state(self) -> None:
        consumer, node_id = self.consumer, self._master
        if not node_id or not consumer.monitored(node_id):
            state = MasterState.NOT_MONITORED
        elif consumer.timed_out(node_id):
            state = MasterState.LOST
        elif consumer.remote_state(node_id) is None:
            state = MasterState.WAITING
        else:
            state = MasterState.ALIVE
        key = Sva.MASTER_STATE.key
        if int(self._store.value(*key)) != state:
            self._store.set(*key, int(state), Origin.DEVICE)
