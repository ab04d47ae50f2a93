"""Past one machine: two node processes on two SocketCAN interfaces joined by a bridge.

vcan0 and vcan1 stand for the CAN interfaces of two hosts; python-can's own bridge
(``python -m can.bridge``, what cannelloni or socketcand do between real hosts) joins them
into one CAN network. One ``svanode`` runs node-IDs 0x20-0x21 on vcan0, another 0x22-0x23 on
vcan1, each started in its own order with nothing shared but the bus; a master on vcan1 finds
all four, reads each node's identity, starts them with one NMT broadcast and opens a valve on
each side of the bridge. See docs/multi-host.md for the recipe on real hosts.

Marked ``socketcan``; skipped without both interfaces (``scripts/hil_vm.sh -k multihost``).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

import can
import canopen
import pytest

from canutil import FrameLog, vcan_available
from sva.profile import Cia301, Command, Sva

from .conftest import SPEED, master_dictionary, scaled
from .test_cross_process import Process

pytestmark = pytest.mark.socketcan

SIDES = {"vcan0": (0x20, 0x21), "vcan1": (0x22, 0x23)}
HB_OPERATIONAL = 0x05


@pytest.fixture
def field(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[Process]]:
    if not (vcan_available("vcan0") and vcan_available("vcan1")):
        pytest.skip("needs SocketCAN vcan0 and vcan1 (run in the vcan VM)")
    procs: list[Process] = []
    try:
        bridge = Process("can.bridge", [
            "-m", "can.bridge", "--bus1-interface", "socketcan", "--bus1-channel", "vcan0",
            "--bus2-interface", "socketcan", "--bus2-channel", "vcan1"])
        procs.append(bridge)
        assert "CAN Bridge" in bridge.next_line()
        for channel, (first, last) in SIDES.items():
            state = tmp_path_factory.mktemp(channel)
            node = Process(f"svanode {channel}", [
                "-m", "sva.cli.svanode", "--bus", channel,
                "--node-id", f"0x{first:02X}-0x{last:02X}", "--serial", f"0x{first:X}00",
                "--speed", str(SPEED), "--params", str(state), "--lss-store", str(state)])
            procs.append(node)
            line = node.next_line()
            assert line.startswith("svanode: 2 nodes"), line
        yield procs
    finally:
        for proc in reversed(procs):
            proc.kill()


def test_nodes_on_two_interfaces_joined_by_a_bridge_are_one_network(
        field: list[Process]) -> None:
    bus = can.Bus(interface="socketcan", channel="vcan1")
    log = FrameLog(timeout=scaled(30))
    network = canopen.Network(bus)
    network.listeners.append(log)
    network.connect()
    try:
        ids = [n for pair in SIDES.values() for n in pair]
        for node_id in ids:  # every node's heartbeat reaches vcan1, through the bridge or not
            log.wait_count(0x700 + node_id, 1)
        serials = {}
        for node_id in ids:
            remote = canopen.RemoteNode(node_id, master_dictionary())
            remote.sdo.RESPONSE_TIMEOUT = scaled(3.0)
            network.add_node(remote)
            obj = Cia301.SERIAL_NUMBER
            serials[node_id] = remote.sdo.upload(obj.index, obj.subindex)
        # each process numbers its own serials from --serial: four distinct identities
        assert len({struct.unpack("<L", s)[0] for s in serials.values()}) == 4
        mark = log.mark()
        network.nmt.state = "OPERATIONAL"  # one broadcast for the whole field
        for node_id in ids:
            log.wait_data(0x700 + node_id, lambda d: d == bytes([HB_OPERATIONAL]), since=mark)
        command = Sva.COMMAND
        for node_id in (0x20, 0x22):  # one valve behind the bridge, one beside the master
            network[node_id].sdo.download(command.index, command.subindex,
                                          bytes([int(Command.OPEN)]))
        last = Sva.LAST_COMMAND
        for node_id in (0x20, 0x22):
            got = network[node_id].sdo.upload(last.index, last.subindex)
            assert got == bytes([int(Command.OPEN)]), (hex(node_id), got)
        for node_id in (0x21, 0x23):
            got = network[node_id].sdo.upload(last.index, last.subindex)
            assert got != bytes([int(Command.OPEN)]), hex(node_id)
    finally:
        network.disconnect()
        bus.shutdown()
    for proc in field[1:]:  # the nodes stop cleanly on SIGTERM
        assert proc.terminate() == 0, proc.describe()
