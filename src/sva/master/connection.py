"""The master's :class:`canopen.Network` and :class:`canopen.RemoteNode`, on a bus the caller owns.

:class:`Connection` builds both from the device's EDS, lets the other parts of the master
attach their subscriptions before the notifier starts (so that no frame of the node is
missed, e.g. the boot-up of a node that is still starting), and stops the notifier again
without shutting the bus down.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from os import PathLike

import can
import canopen

from sva.master.errors import MasterError

logger = logging.getLogger(__name__)

__all__ = ["Attach", "Connection"]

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
