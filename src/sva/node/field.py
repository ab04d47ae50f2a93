"""Many actuator nodes in one process, on one bus: a :class:`NodeSet`.

Each node is a complete :class:`~sva.node.app.ActuatorNode` (its own firmware, I/O and
object dictionary, its own parameter and LSS files); what they share is what a process
would otherwise have once per node:

* **one receive path**: one python-can :class:`can.Notifier` on the bus, whose listener
  routes each frame by COB-ID to the devices that subscribed to it, with one lookup in a
  table kept in step with every node's subscriptions
  (:attr:`~sva.node.dispatch.FrameDispatcher.data_ids`: NMT and SYNC reach every node, SDO,
  RPDO and heartbeat-consumer frames only their node, LSS every node, as LSS addresses by
  identity). Error, remote and extended frames go to every node (each counts them);
* **one real-time loop thread**, stepping every node each period
  (:func:`~sva.node.app.run_periods`);
* **the wire between them**: on a real line every station hears every other, but a bus
  object does not hand a frame back to its own sender. A node's frame that another node of
  the set subscribed to (a heartbeat it consumes, a PDO it maps) is handed over by one
  delivery thread of the set, after the frame went to the bus. It runs outside every device
  lock, because a node sends with its own lock held: two nodes delivering to each other
  directly could deadlock.

* **one set of receive filters**: with ``receive_filters``, the set's bus is filtered to the
  union of its nodes' CAN-IDs (:func:`~sva.node.dispatch.covering_filters`: at most
  :data:`~sva.node.dispatch.FILTER_LIMIT` filters, merged wider rather than ever narrower
  than a node needs), kept in step with every node's table (a COB-ID written by SDO, a
  node-ID set by LSS). On a hub session the hub then relays the set only those frames;

* **the heap**: while the set runs, the start-up heap (every node's object dictionary,
  firmware and world) is frozen out of the garbage collector's reach (:mod:`sva.node.heap`):
  a full collection over it would stall the loop, and every node with it.

Usage::

    field = NodeSet(bus)
    for node_id in range(0x20, 0x2C):
        field.add(ActuatorNode(field.port(), node_id, eds, config, io=World(config),
                               use_notifier=False))
    with field:                      # start(): devices, then the receive path, then the loop
        ...

Each node is built on a :meth:`NodeSet.port` of its own (a thin bus sending on the set's), with
``use_notifier=False``. The set does not shut the bus down.
"""

from __future__ import annotations

import functools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can

from sva.node import heap
from sva.node.app import ActuatorNode, run_periods
from sva.node.dispatch import covering_filters
from sva.profile import Cia301
from sva.profile.lss import UNCONFIGURED

logger = logging.getLogger(__name__)

#: Poll period of the delivery thread (bounds how long a stop takes to notice).
_POLL = 0.05


class _Port(can.BusABC):
    """The bus one node of a set sends on: the set's bus, plus the delivery to the set's
    other nodes. Receiving goes through the set's Notifier, never through a port."""

    def __init__(self, field: NodeSet) -> None:
        self._field = field
        self.owner: ActuatorNode | None = None  # set by NodeSet.add
        self.channel_info = f"{field.bus.channel_info} (node set)"
        super().__init__(channel=getattr(field.bus, "channel", None) or "node-set")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._field.bus.send(msg, timeout)
        self._field._loop_back(self.owner, msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False  # pragma: no cover - the Notifier reads the set's bus

    def shutdown(self) -> None:
        super().shutdown()  # the set's bus is the set owner's to shut down

    def __del__(self) -> None:
        pass  # no resource of its own: BusABC's warning about a bus not shut down is moot


class _Router(can.Listener):
    """The set's one listener: routes each received frame to the nodes that want it."""

    def __init__(self, field: NodeSet) -> None:
        self._field = field
        self.unrouted = 0  # data frames no node subscribed to

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            for node in self._field.nodes:  # each device counts what it ignores, as alone
                node.device.listener.on_message_received(msg)
            return
        nodes = self._field._routes.get(msg.arbitration_id)
        if nodes is None:
            self.unrouted += 1
            return
        for node in nodes:
            node.device.listener.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        # Every device counts the error (and one of them throttles the Notifier thread).
        for node in self._field.nodes:
            node.device.listener.on_error(exc)


class NodeSet:
    """Several :class:`~sva.node.app.ActuatorNode` on one bus, sharing a receive path and a
    loop thread (see the module docstring).

    :param bus: the bus; the set does not shut it down.
    :param clock: the loop's clock (the nodes' own clocks run their device timers).
    :param max_lag: seconds the loop may fall behind before it carries on from now.
    :param freeze_heap: at :meth:`start`, collect the start-up garbage and freeze the heap
        while the set runs (:mod:`sva.node.heap`): a full collection on the loop thread
        would otherwise stall every node of the set for about 10 ms per node.
    :param receive_filters: while the set runs, filter its bus to the union of its nodes'
        CAN-IDs (see the module docstring); for a bus the set has to itself.
    """

    def __init__(self, bus: can.BusABC, *, clock: Callable[[], float] = time.monotonic,
                 max_lag: float = 1.0, freeze_heap: bool = True,
                 receive_filters: bool = False) -> None:
        self.bus = bus
        self.receive_filters = receive_filters
        #: Held while the routes or the filters change (from any node's subscription).
        self._table_lock = threading.Lock()
        #: Data-frame CAN-ID -> the running nodes subscribed to it, in the set's order. Kept in
        #: step with every node's table and replaced whole on a change, so that the receive
        #: path routes a frame with one lookup, not one question per node.
        self._routes: dict[int, tuple[ActuatorNode, ...]] = {}
        self._data_ids: dict[ActuatorNode, frozenset[int]] = {}  # what each node routes
        self._can_ids: dict[ActuatorNode, frozenset[int]] = {}  # and filters (remote too)
        self._filters_saved: Any = None
        self._filtering = False
        self._filters_set: list[dict[str, Any]] | None = None
        #: Receive filter sets applied to the bus (for tests and logs).
        self.filter_changes = 0
        self.freeze_heap = freeze_heap
        self._heap_held = False
        self._clock = clock
        self.max_lag = max_lag
        self._nodes: tuple[ActuatorNode, ...] = ()
        self._order: dict[ActuatorNode, int] = {}  # each node's place in the set (routes)
        self._router = _Router(self)
        self._notifier: can.Notifier | None = None
        self._stop = threading.Event()
        self._loop: threading.Thread | None = None
        self._delivery: threading.Thread | None = None
        self._local: queue.SimpleQueue[tuple[ActuatorNode | None, can.Message]] = (
            queue.SimpleQueue())
        self.local_frames = 0  # frames handed from one node of the set to another
        #: Set when every node's loop failed (each node's own ``failed`` says which).
        self.failed = threading.Event()

    # -- members -------------------------------------------------------------------------
    @property
    def nodes(self) -> tuple[ActuatorNode, ...]:
        return self._nodes

    def __len__(self) -> int:
        return len(self._nodes)

    def __iter__(self) -> Iterator[ActuatorNode]:
        return iter(self._nodes)

    def node(self, node_id: int) -> ActuatorNode:
        """The member with ``node_id``. :raises KeyError: if none has it."""
        for node in self._nodes:
            if node.node_id == node_id:
                return node
        raise KeyError(f"no node 0x{node_id:02X} in the set")

    def port(self) -> can.BusABC:
        """A bus to build one node of the set on (one per node: it marks the node's frames,
        which the set's other nodes then hear, as on a real line)."""
        return _Port(self)

    def add(self, node: ActuatorNode) -> ActuatorNode:
        """Add a node built on a :meth:`port` with ``use_notifier=False``, before
        :meth:`start`.

        :raises ValueError: if it was built otherwise, its node-ID or serial number is taken,
            its control period differs from the others', or the set is running.
        """
        if self.running:
            raise ValueError("nodes are added before the set starts")
        port = node.device.bus
        if not isinstance(port, _Port) or port._field is not self or port.owner is not None:
            raise ValueError("each node of the set is built on a port of its own "
                             "(NodeSet.port())")
        if node.use_notifier:
            raise ValueError("a node of the set is built with use_notifier=False: the set "
                             "receives for it")
        for other in self._nodes:
            if node.node_id != UNCONFIGURED and other.node_id == node.node_id:
                raise ValueError(f"node-ID 0x{node.node_id:02X} is in the set already")
            if _serial(other) == _serial(node):
                raise ValueError(f"serial number 0x{_serial(node):08X} is in the set "
                                 "already (LSS needs distinct ones)")
            if abs(other.period - node.period) > 1e-12:
                raise ValueError("every node of a set runs the same control period and speed")
        port.owner = node
        self._order[node] = len(self._nodes)
        self._nodes = (*self._nodes, node)
        return node

    # -- life cycle ----------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._notifier is not None

    def start(self, *, thread: bool = True) -> None:
        """Start every node's CANopen services (boot-up each), the receive path and, with
        ``thread``, the loop (without: call :meth:`step` or :meth:`run` yourself)."""
        if self.running:
            raise ValueError("the node set is running already")
        if not self._nodes:
            raise ValueError("a node set needs at least one node")
        self._stop.clear()
        self.failed.clear()
        self._delivery = threading.Thread(target=self._deliver, name="sva-field-wire",
                                          daemon=True)
        self._delivery.start()
        started: list[ActuatorNode] = []
        try:
            for node in self._nodes:
                self._watch(node)  # its start subscribes: an earlier node's frames reach it
                node.start(thread=False)
                self._watch(node)  # (again: a node's own ReceiveFilters took the hook)
                started.append(node)
            if self.receive_filters:  # before the set receives: nothing it needs is missed
                self._attach_filters()
            self._notifier = can.Notifier(self.bus, [self._router], timeout=0.02)
        except BaseException:
            for node in started:
                node.stop()
            self._detach_filters()
            self._unwatch()
            self._end_delivery()
            raise
        logger.info("node set: %d node(s) on %s", len(self._nodes), self.bus.channel_info)
        if self.freeze_heap and not self._heap_held:  # after the boot-ups, before the loop
            heap.hold()
            self._heap_held = True
        if thread:
            self._loop = threading.Thread(target=self.run, name="sva-field-loop", daemon=True)
            self._loop.start()

    def stop(self) -> None:
        """Stop the loop, every node's services, then the receive path. Safe to call twice."""
        self._stop.set()
        loop, self._loop = self._loop, None
        if loop is not None and loop is not threading.current_thread():
            loop.join(timeout=5.0)
        for node in self._nodes:
            node.stop()
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(timeout=2.0)
        self._end_delivery()
        self._detach_filters()
        self._unwatch()
        if self._heap_held:
            self._heap_held = False
            heap.release()

    def __enter__(self) -> NodeSet:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the loop ------------------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        """Step every node in (scaled) real time until :meth:`stop` or ``duration`` s."""
        run_periods(self._nodes, self._clock, self._stop, self.max_lag, duration)
        if all(node.failed.is_set() for node in self._nodes):
            self.failed.set()

    def step(self, now: float | None = None) -> int:
        """One control period of every node that has not failed, at ``now`` (for tests on a
        fake clock); returns how many stepped."""
        t = self._clock() if now is None else now
        stepped = 0
        for node in self._nodes:
            if not node.failed.is_set() and node.step(t):
                stepped += 1
        if not stepped:
            self.failed.set()
        return stepped

    # -- statistics ----------------------------------------------------------------------
    @property
    def unrouted_frames(self) -> int:
        """Data frames received that no node subscribed to."""
        return self._router.unrouted

    def summary(self) -> dict[str, Any]:
        """Per-node loop counters and the worst node's, for logs and status lines."""
        rows = [{"node_id": n.node_id, "steps": n.stats.steps, "overruns": n.stats.overruns,
                 "max_step_us": n.stats.max_step_us, "failed": n.failed.is_set()}
                for n in self._nodes]
        worst = max(rows, key=lambda r: r["overruns"] / max(1, r["steps"]), default=None)
        return {"nodes": len(rows), "per_node": rows, "worst": worst,
                "local_frames": self.local_frames, "unrouted_frames": self.unrouted_frames}

    # -- receive filters ---------------------------------------------------------------
    @property
    def bus_filters(self) -> list[dict[str, Any]] | None:
        """The filters the set put on its bus (``None``: none, every frame)."""
        return self._filters_set

    def _attach_filters(self) -> None:
        with self._table_lock:
            self._filters_saved = self.bus.filters
            self._filtering = True
            self._refilter()

    def _detach_filters(self) -> None:
        with self._table_lock:
            if not self._filtering:
                return
            self._filtering = False
            self._apply(self._filters_saved)
            self._filters_set = None

    def _refilter(self) -> None:
        """The bus gets the union of every node's CAN-IDs (under the table lock)."""
        filters = covering_filters(frozenset().union(*self._can_ids.values()))
        if filters != self._filters_set:
            self._filters_set = filters
            self._apply(filters)

    # -- routes --------------------------------------------------------------------------
    def _watch(self, node: ActuatorNode) -> None:
        """Follow ``node``'s subscription table from now on (routes; filters while set)."""
        node.device.listener.watch(functools.partial(self._table_changed, node))

    def _unwatch(self) -> None:
        for node in self._nodes:
            hook = node.device.listener.on_change
            if isinstance(hook, functools.partial) and hook.func == self._table_changed:
                node.device.listener.on_change = None
        with self._table_lock:
            self._routes, self._data_ids, self._can_ids = {}, {}, {}

    def _table_changed(self, node: ActuatorNode, can_ids: frozenset[int]) -> None:
        """``node``'s table changed: the routes of the IDs it took or dropped change (a
        COB-ID written by SDO, a node-ID set by LSS, a stop), and the bus filters follow.
        Called under that node's subscription lock; touches no other node's lock, so two
        nodes changing at once cannot deadlock."""
        data_ids = node.device.listener.data_ids
        with self._table_lock:
            old = self._data_ids.get(node, frozenset())
            if data_ids != old:
                routes = dict(self._routes)
                for can_id in old - data_ids:
                    rest = tuple(n for n in routes[can_id] if n is not node)
                    if rest:
                        routes[can_id] = rest
                    else:
                        del routes[can_id]
                for can_id in data_ids - old:
                    routes[can_id] = tuple(sorted((*routes.get(can_id, ()), node),
                                                  key=self._order.__getitem__))
                self._data_ids[node] = data_ids
                self._routes = routes
            self._can_ids[node] = can_ids
            if self._filtering:
                self._refilter()

    def _apply(self, filters: Any) -> None:
        try:
            self.bus.set_filters(filters)
            self.filter_changes += 1
        except Exception as exc:  # a bus that cannot filter still works, unfiltered
            logger.warning("node set: cannot set receive filters on %s: %s", self.bus, exc)

    # -- between the nodes ---------------------------------------------------------------
    def _loop_back(self, sender: ActuatorNode | None, msg: can.Message) -> None:
        """``sender`` sent ``msg``: queue it for the set's other nodes that subscribed to it."""
        if sender is None or len(self._nodes) < 2 or msg.is_extended_id or msg.is_remote_frame:
            return
        if any(n is not sender for n in self._routes.get(msg.arbitration_id, ())):
            self._local.put((sender, msg))

    def _deliver(self) -> None:
        while not self._stop.is_set():
            try:
                sender, msg = self._local.get(timeout=_POLL)
            except queue.Empty:
                continue
            if sender is None:
                continue  # the stop marker
            self.local_frames += 1
            for node in self._routes.get(msg.arbitration_id, ()):
                if node is not sender:
                    node.device.listener.on_message_received(msg)

    def _end_delivery(self) -> None:
        self._stop.set()
        self._local.put((None, can.Message()))
        delivery, self._delivery = self._delivery, None
        if delivery is not None:
            delivery.join(timeout=2.0)


def _serial(node: ActuatorNode) -> int:
    sn = Cia301.SERIAL_NUMBER
    return int(node.device.get_value(sn.index, sn.subindex))

