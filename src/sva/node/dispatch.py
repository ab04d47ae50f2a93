"""Frame dispatcher: routes received frames by COB-ID to the services' handlers.

It is the device's only :class:`can.Listener`. Every handler runs guarded, with the device
lock held: an exception is logged and counted (:attr:`FrameDispatcher.handler_errors`) and
the next handler (and the next frame) is served anyway, because one bad frame or one faulty
service must not silence the node.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, cast

import can
from can.typechecking import CanFilters

from sva.profile.cob import CAN_ID_MASK

logger = logging.getLogger(__name__)

#: ``(can_id, data, timestamp)``.
Handler = Callable[[int, bytes, float], None]
#: ``(can_id, dlc, timestamp)`` -> whether the remote request was taken (else: ignored).
RemoteHandler = Callable[[int, int, float], bool]
#: After a receive error on a running device: a dead bus raises at once, so do not spin.
BUS_ERROR_BACKOFF = 0.01


class FrameDispatcher(can.Listener):
    """Routes received frames by COB-ID to guarded handlers.

    :param lock: the device lock, held while handlers run.
    :param is_running: whether frames are to be served (False: they are dropped uncounted).
    """

    def __init__(self, lock: threading.RLock, is_running: Callable[[], bool]) -> None:
        self._lock = lock
        self._is_running = is_running
        # Replaced as a whole on every change, so that the Notifier thread reads a consistent
        # table without taking the subscription lock.
        self._handlers: dict[int, tuple[Handler, ...]] = {}
        #: Remote frames (RTR) are served by one producer per CAN-ID (a TPDO), no other service.
        self._remote: dict[int, RemoteHandler] = {}
        self._subscriptions = threading.Lock()
        #: Called with the subscribed CAN-IDs after every change of the table (under the
        #: subscription lock, so calls arrive in the order of the changes): the device keeps
        #: its bus's receive filters in step with it.
        self.on_change: Callable[[frozenset[int]], None] | None = None
        self.frames_received = 0
        #: Error, extended-ID and CAN FD frames, and remote frames no TPDO answered.
        self.frames_ignored = 0
        self.handler_errors = 0
        self.bus_errors = 0
        self._failing = False  # the last receive failed, no frame since
        self._errors_since_ok = 0

    def subscribe(self, can_id: int, handler: Handler) -> None:
        with self._subscriptions:
            current = self._handlers.get(can_id, ())
            if handler not in current:
                self._handlers = {**self._handlers, can_id: (*current, handler)}
                self._changed()

    def unsubscribe(self, can_id: int, handler: Handler) -> None:
        with self._subscriptions:
            current = tuple(h for h in self._handlers.get(can_id, ()) if h != handler)
            handlers = dict(self._handlers)
            if current:
                handlers[can_id] = current
            else:
                handlers.pop(can_id, None)
            if handlers.keys() != self._handlers.keys():
                self._handlers = handlers
                self._changed()
            else:
                self._handlers = handlers

    def subscribe_remote(self, can_id: int, handler: RemoteHandler) -> None:
        """Remote frames on ``can_id`` go to ``handler`` (replacing any before)."""
        with self._subscriptions:
            known = can_id in self._remote
            self._remote = {**self._remote, can_id: handler}
            if not known:
                self._changed()

    def unsubscribe_remote(self, can_id: int) -> None:
        with self._subscriptions:
            if can_id in self._remote:
                self._remote = {k: h for k, h in self._remote.items() if k != can_id}
                self._changed()

    def clear(self) -> None:
        with self._subscriptions:
            self._handlers = {}
            self._remote = {}
            self._changed()

    def watch(self, hook: Callable[[frozenset[int]], None]) -> None:
        """Make ``hook`` the :attr:`on_change` and call it once with the table as it is, under
        the subscription lock: no change on another thread slips in between the two."""
        with self._subscriptions:
            self.on_change = hook
            hook(self.can_ids)

    @property
    def data_ids(self) -> frozenset[int]:
        """The CAN-IDs a handler takes data frames on (for one receiver that routes the
        frames of a bus to several devices: :mod:`sva.node.field`)."""
        return frozenset(self._handlers)

    @property
    def can_ids(self) -> frozenset[int]:
        """Every CAN-ID a service takes frames on: data frames and remote requests."""
        return frozenset(self._handlers) | frozenset(self._remote)

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self.can_ids)

    def on_message_received(self, msg: can.Message) -> None:
        handlers = self._handlers.get(msg.arbitration_id, ())
        if msg.is_error_frame or msg.is_extended_id or msg.is_fd:
            with self._lock:
                self.frames_ignored += 1
            return
        if msg.is_remote_frame:
            self._on_remote(msg)
            return
        with self._lock:
            if self._failing:
                logger.info("Bus receiving again after %d receive errors", self._errors_since_ok)
                self._failing, self._errors_since_ok = False, 0
            if not self._is_running():
                return
            self.frames_received += 1
            data = bytes(msg.data)
            for handler in handlers:
                try:
                    handler(msg.arbitration_id, data, msg.timestamp)
                except Exception:
                    self.handler_errors += 1
                    logger.exception(
                        "Handler failed for frame 0x%03X %s", msg.arbitration_id, data.hex()
                    )

    def _on_remote(self, msg: can.Message) -> None:
        """A remote frame goes to the one producer of its CAN-ID, never to a data handler
        (an SDO server or NMT slave would take its empty data as a request)."""
        remote = self._remote.get(msg.arbitration_id)
        with self._lock:
            taken = False
            if remote is not None and self._is_running():
                try:
                    taken = remote(msg.arbitration_id, msg.dlc, msg.timestamp)
                except Exception:
                    self.handler_errors += 1
                    logger.exception("Remote request handler failed for 0x%03X",
                                     msg.arbitration_id)
            if taken:
                self.frames_received += 1
            else:
                self.frames_ignored += 1

    def on_error(self, exc: Exception) -> None:
        # A dead bus raises on every receive: one ERROR line when receiving starts failing,
        # one INFO line when a frame comes in again, the errors between only counted.
        with self._lock:
            self.bus_errors += 1
            running = self._is_running()
            first = not self._failing
            self._failing = True
            self._errors_since_ok += 1
        if first:
            logger.error("Bus receive error: %s (further errors are counted, not logged, "
                         "until a frame is received again)", exc)
        else:
            logger.debug("Bus receive error: %s", exc)
        if running:
            time.sleep(BUS_ERROR_BACKOFF)  # throttling the Notifier thread, not synchronising


#: Filters at most in one set of receive filters: what the loopback hub holds per client
#: (:data:`sva.bus.wire.MAX_FILTERS`). Past it the hub would refuse the set, and relay every
#: frame; :func:`covering_filters` merges instead.
FILTER_LIMIT = 64
#: Aggregated blocks past which :func:`covering_filters` gives up merging (and filters
#: nothing): a guard on the cost of the greedy merge for identifiers with no structure.
_MERGE_BOUND = 512
_ID_BITS = CAN_ID_MASK.bit_length()


def covering_filters(can_ids: Iterable[int],
                     limit: int = FILTER_LIMIT) -> list[dict[str, Any]] | None:
    """At most ``limit`` python-can filters (11-bit ``can_id`` / ``can_mask``) matching every
    one of ``can_ids``, and as few other identifiers as a greedy merge finds.

    Each filter is an aligned block of identifiers (a mask of contiguous high bits). The IDs
    are first aggregated exactly (two sibling blocks are one block twice the size: the SDO
    requests 0x620..0x62F of 16 nodes are one filter); while more than ``limit`` blocks are
    left, the two neighbours whose smallest common block adds the fewest identifiers merge.
    A filter may so let through frames no service asked for, never drop one a service needs.
    ``[]`` for no IDs (python-can: every frame), ``None`` (every frame) when the IDs are too
    scattered to merge cheaply.
    """
    blocks = [(can_id, 0) for can_id in sorted(set(can_ids))]  # (base, log2 of size)
    for bits in range(_ID_BITS):  # exact aggregation, one level at a time
        merged: list[tuple[int, int]] = []
        j = 0
        while j < len(blocks):
            base, k = blocks[j]
            if (k == bits and base & ((2 << bits) - 1) == 0 and j + 1 < len(blocks)
                    and blocks[j + 1] == (base + (1 << bits), bits)):
                merged.append((base, bits + 1))
                j += 2
            else:
                merged.append((base, k))
                j += 1
        blocks = merged
    if len(blocks) > _MERGE_BOUND:
        return None
    while len(blocks) > limit:
        best, best_cost = 0, 1 << (_ID_BITS + 1)
        for i in range(len(blocks) - 1):
            cost = _merge_cost(blocks[i], blocks[i + 1])
            if cost < best_cost:
                best, best_cost = i, cost
        blocks = _merge(blocks, best)
    return [{"can_id": base, "can_mask": CAN_ID_MASK & ~((1 << k) - 1), "extended": False}
            for base, k in blocks]


def _enclosing(lo: tuple[int, int], hi: tuple[int, int]) -> tuple[int, int]:
    """The smallest aligned block holding blocks ``lo`` and ``hi`` (``lo`` first)."""
    last = hi[0] + (1 << hi[1]) - 1
    k = (lo[0] ^ last).bit_length()
    return lo[0] >> k << k, k


def _merge_cost(lo: tuple[int, int], hi: tuple[int, int]) -> int:
    # Identifiers the common block adds (an upper bound: it may hold other blocks too).
    return (1 << _enclosing(lo, hi)[1]) - (1 << lo[1]) - (1 << hi[1])


def _merge(blocks: list[tuple[int, int]], i: int) -> list[tuple[int, int]]:
    """``blocks`` with ``blocks[i]`` and ``blocks[i + 1]`` replaced by their common block,
    which swallows every block inside it (blocks are disjoint and sorted, so a run of them)."""
    base, k = _enclosing(blocks[i], blocks[i + 1])
    end = base + (1 << k)
    inside = [j for j, (b, _k) in enumerate(blocks) if base <= b < end]
    return [*blocks[:inside[0]], (base, k), *blocks[inside[-1] + 1:]]


class ReceiveFilters:
    """Keeps a bus's receive filters (:meth:`can.BusABC.set_filters`) to the CAN-IDs a
    dispatcher's services subscribe (NMT, SYNC, SDO, RPDOs, LSS, consumed heartbeats, and the
    valid TPDOs that allow remote requests: a filter matches remote frames too), in
    step with every change of its table (a COB-ID written by SDO, a new node-ID by LSS).

    For a bus the device has to itself: :meth:`attach` once the device has started (its
    services have subscribed: the filters are set once, not at each subscription),
    :meth:`detach` (the bus's own filters back) before it stops. Frames filtered out are
    not counted in the device's statistics. On SocketCAN the kernel filters; on python-can's
    virtual interface python-can does, in :meth:`~can.BusABC.recv`; on a session of the
    loopback hub (:class:`sva.bus.remote.HubClientBus`) ``set_filters`` sends them to the
    hub too, which then relays the node only the frames they match. More IDs than
    :data:`FILTER_LIMIT` are merged into fewer, wider filters (:func:`covering_filters`).
    A :class:`~sva.node.field.NodeSet` keeps its bus to the union of its nodes' IDs the same
    way.
    """

    def __init__(self, bus: can.BusABC, dispatcher: FrameDispatcher) -> None:
        self.bus = bus
        self._dispatcher = dispatcher
        self._saved: CanFilters | None = None

    def attach(self) -> None:
        self._saved = self.bus.filters
        self._dispatcher.watch(self._follow)

    def detach(self) -> None:
        self._dispatcher.on_change = None
        self._set(self._saved)

    def _follow(self, can_ids: frozenset[int]) -> None:
        # (no IDs: python-can's empty filter list receives everything, as before a start)
        self._set(cast("CanFilters | None", covering_filters(can_ids)))

    def _set(self, filters: CanFilters | None) -> None:
        try:
            self.bus.set_filters(filters)
        except Exception as exc:  # a bus that cannot filter still works, unfiltered
            logger.warning("Cannot set receive filters on %s: %s", self.bus, exc)
