"""The rig of the LSS and SIIS start-up tests: a canopen master (its LssMaster included) and
in-process ActuatorNodes, each with its own LSS store, all on one bus (virtual or SocketCAN)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import can
import canopen
from can.interfaces import virtual

from canutil import FrameLog
from sva.node.app import ActuatorNode
from sva.node.lss import LssStore
from sva.profile.lss import UNCONFIGURED
from sva.world import World

from .conftest import EDS, SPEED, open_transport, scaled

_numbers = itertools.count()


@dataclass
class NodesOnOneBus:
    transport: str
    channel: str
    tmp: Path
    log: FrameLog
    network: canopen.Network
    buses: list[can.BusABC]
    nodes: list[ActuatorNode]

    def store(self, serial: int) -> LssStore:
        return LssStore(self.tmp / f"lss-sn-{serial:08X}.json")

    def start_node(self, serial: int, node_id: int = UNCONFIGURED, *,
                   autostart: bool = True) -> ActuatorNode:
        """A started node with serial number ``serial`` and its LSS store in ``tmp``."""
        bus = open_transport(self.transport, self.channel)
        self.buses.append(bus)
        node = ActuatorNode(bus, node_id, EDS, io=World(), speed=SPEED, serial_number=serial,
                            lss_store=self.store(serial), autostart=autostart)
        self.nodes.append(node)
        node.start()
        return node

    def boot_ups(self, since: int) -> list[int]:
        """The node-IDs of the boot-up frames logged after ``since``, in order."""
        return [m.arbitration_id - 0x700 for m in self.log.frames(since=since)
                if 0x701 <= m.arbitration_id <= 0x77F and bytes(m.data) == b"\x00"]


Rig = TypeVar("Rig", bound=NodesOnOneBus)


@contextmanager
def nodes_on_one_bus(kind: type[Rig], tmp: Path, transport: str) -> Iterator[Rig]:
    """A connected master on a fresh channel; at the end every node stopped, every bus shut
    down, and (virtual) no bus left on the channel."""
    channel = f"sva-hil-lss-{next(_numbers)}"
    master_bus = open_transport(transport, channel)
    log = FrameLog(timeout=scaled(5))
    network = canopen.Network(master_bus)
    network.listeners.append(log)
    network.NOTIFIER_CYCLE = 0.02
    network.connect()
    rig = kind(transport, channel, tmp, log, network, [master_bus], [])
    try:
        yield rig
    finally:
        for node in rig.nodes:
            node.stop()
        network.disconnect()
        for bus in rig.buses:
            bus.shutdown()
        assert channel not in virtual.channels
