"""The master's :class:`canopen.Network` and :class:`canopen.RemoteNode`, on a bus the caller owns.

:class:`Connection` builds both from the device's EDS, lets the other parts of the master
attach their subscriptions before the notifier starts (so that no frame of the node is
missed, e.g. the boot-up of a node that is still starting), and stops the notifier again
without shutting the bus down.

:class:`MasterLines` is the master's bus on two CAN lines (``--bus`` twice): it sends on one
line, receives from both, and fails over to the other line when an SDO request goes
unanswered (see its docstring); :class:`Connection` then lets canopen re-send each request
once, which is what carries it to the other line.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from os import PathLike
from typing import Any

import can
import canopen
from can.broadcastmanager import CyclicSendTaskABC

from sva.bus.lines import TwoLineBus
from sva.master.errors import MasterError
from sva.profile import Line, cob

logger = logging.getLogger(__name__)

__all__ = ["Attach", "Connection", "MasterLines", "resend_on_other_line"]

#: Called with the new network and node before the notifier starts.
Attach = Callable[[canopen.Network, canopen.RemoteNode], None]


class Connection:
    """The canopen objects of one master for one node.

    :param bus: the python-can bus (not shut down by :meth:`close`).
    :param node_id: node-ID of the actuator, 1..127.
    :param eds_path: the device's EDS.
    :param sdo_timeout: SDO response timeout in seconds.
    :param notifier_cycle: receive timeout of the notifier thread (bounds :meth:`close`).
    """

    def __init__(self, bus: can.BusABC, node_id: int, eds_path: str | PathLike[str], *,
                 sdo_timeout: float, notifier_cycle: float) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node-ID must be 1..127, not {node_id}")
        self.bus = bus
        self.node_id = node_id
        self.eds_path = eds_path
        self.sdo_timeout = sdo_timeout
        self.notifier_cycle = notifier_cycle
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None

    def open(self, *attach: Attach) -> canopen.RemoteNode:
        """Build the network and the node, run ``attach(network, node)`` for each, then
        start the notifier (no frame is sent: the node may still be booting)."""
        if self._network is not None:
            raise MasterError("already connected")
        network = canopen.Network(self.bus)
        network.NOTIFIER_CYCLE = self.notifier_cycle
        node = canopen.RemoteNode(self.node_id,
                                  canopen.import_od(str(self.eds_path), self.node_id))
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
        resend_on_other_line(node, self.bus)
        network.add_node(node)
        for hook in attach:
            hook(network, node)
        network.connect()
        self._network, self._node = network, node
        logger.info("master for node 0x%02X on %s", self.node_id, self.bus.channel_info)
        return node

    def close(self) -> bool:
        """Stop the notifier and forget the node; the bus stays open. False if it was not
        open."""
        network, self._network = self._network, None
        self._node = None
        if network is None:
            return False
        if network.notifier is not None:
            network.notifier.stop(max(1.0, 10 * self.notifier_cycle))
            network.notifier = None
        network.bus = None  # ours to forget, the caller's to shut down
        logger.info("master for node 0x%02X closed", self.node_id)
        return True

    @property
    def connected(self) -> bool:
        return self._network is not None

    @property
    def network(self) -> canopen.Network:
        if self._network is None:
            raise MasterError("not connected: call connect() first")
        return self._network

    @property
    def node(self) -> canopen.RemoteNode:
        if self._node is None:
            raise MasterError("not connected: call connect() first")
        return self._node


def resend_on_other_line(node: canopen.RemoteNode, bus: can.BusABC | None) -> None:
    """On :class:`MasterLines`, let canopen re-send an unanswered SDO request of ``node`` once
    (two tries in all; canopen's default is one): MasterLines sends the re-send on the other
    line. On one line there is no other line to try, so the default stays."""
    if isinstance(bus, MasterLines):
        node.sdo.MAX_RETRIES = 2


_SDO_REQUESTS = range(cob.SDO_RX_BASE + 1, cob.SDO_RX_BASE + 0x80)
_SDO_ANSWERS = range(cob.SDO_TX_BASE + 1, cob.SDO_TX_BASE + 0x80)
_HEARTBEATS = range(cob.HEARTBEAT_BASE + 1, cob.HEARTBEAT_BASE + 0x80)


class MasterLines(TwoLineBus):
    """The master's bus on two lines (A, the default, and B): what it sends goes on the
    current line; it receives from both.

    Failover: canopen re-sends an SDO request, byte for byte, when no answer came within
    its response timeout (:class:`Connection` allows one re-send). A request sent again while
    the same request to that node is still unanswered means the current line lost it (or its
    answer), so the line is switched first: the re-send goes out on the other line, after an
    "indicate active interface" (0x07F) there that moves the nodes' PDOs and EMCYs over too.
    A send that fails on the current line also switches. The wait before a failover is one
    SDO response timeout (``svamaster --sdo-timeout``, 1 s by default).

    :param lines: the buses of line A and B (owned: shut down with this one).
    :param line: the line to start on.
    """

    def __init__(self, lines: Sequence[can.BusABC], *, line: Line = Line.A,
                 **kwargs: Any) -> None:
        self._lock = threading.Lock()
        self.current = line
        self.failovers = 0
        self.frames = [0, 0]
        self.indications = [0, 0]  # 0x07F seen per line: some node announced a switch to it
        self._pending: dict[int, bytes] = {}
        self._heard: dict[tuple[Line, int], float] = {}
        self._tasks: list[CyclicSendTaskABC] = []
        super().__init__(lines, **kwargs)

    def use(self, line: Line) -> None:
        """Send on ``line`` from now on and tell the nodes (0x07F on that line)."""
        with self._lock:
            self.current = line
        self.send_on(line, can.Message(arbitration_id=cob.INDICATE_ACTIVE_INTERFACE,
                                       is_extended_id=False))
        logger.info("master: using line %s", line.name)

    def heard(self, since: float = 0.0) -> dict[int, set[Line]]:
        """node-ID -> the lines its heartbeat came on (at or after monotonic ``since``)."""
        with self._lock:
            nodes: dict[int, set[Line]] = {}
            for (line, node_id), t in self._heard.items():
                if t >= since:
                    nodes.setdefault(node_id, set()).add(line)
            return nodes

    def start_heartbeat(self, node_id: int, period: float) -> None:
        """Produce a heartbeat (state OPERATIONAL) on both lines, as a SIIS master does: the
        nodes' line supervision counts heartbeats per line. Stopped by :meth:`shutdown`."""
        msg = can.Message(arbitration_id=cob.heartbeat(node_id), data=b"\x05",
                          is_extended_id=False)
        for bus in self.lines:
            task = bus.send_periodic(msg, period)
            assert isinstance(task, CyclicSendTaskABC)
            self._tasks.append(task)

    def _accept(self, line: int, msg: can.Message) -> bool:
        which, can_id = Line(line), msg.arbitration_id
        with self._lock:
            self.frames[line] += 1
            if can_id in _SDO_ANSWERS:
                self._pending.pop(can_id - cob.SDO_TX_BASE + cob.SDO_RX_BASE, None)
            elif can_id in _HEARTBEATS:
                self._heard[(which, can_id - cob.HEARTBEAT_BASE)] = time.monotonic()
            elif can_id == cob.INDICATE_ACTIVE_INTERFACE:
                self.indications[line] += 1
        return True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        can_id, data = msg.arbitration_id, bytes(msg.data)
        with self._lock:
            resent = can_id in _SDO_REQUESTS and self._pending.get(can_id) == data
            if can_id in _SDO_REQUESTS:
                self._pending[can_id] = data
            line = self.current
        if resent:
            line = self._fail_over(line, f"no SDO answer from node "
                                         f"0x{can_id - cob.SDO_RX_BASE:02X}")
        try:
            self.send_on(line, msg, timeout)
        except can.CanError as exc:
            line = self._fail_over(line, str(exc))
            self.send_on(line, msg, timeout)

    def _fail_over(self, line: Line, why: str) -> Line:
        with self._lock:
            if self.current != line:  # another thread switched already
                return self.current
            self.failovers += 1
        logger.warning("line %s: %s: failing over to line %s", line.name, why, line.other.name)
        try:
            self.use(line.other)
        except can.CanError as exc:
            logger.warning("cannot indicate line %s: %s", line.other.name, exc)
        return line.other

    def shutdown(self) -> None:
        for task in self._tasks:
            task.stop()
        self._tasks.clear()
        super().shutdown()
