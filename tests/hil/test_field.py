"""HIL: twelve valves on one bus, commanded together by one plain canopen master.

* one process: a :class:`~sva.node.field.NodeSet` of 12 nodes (0x20..0x2B) on a python-can
  virtual bus, the master on its own bus of the same channel;
* several processes: three ``svanode --node-id FIRST-LAST`` processes of four nodes each on
  a loopback hub (run in this process), the master a hub client.

The master (``canopen.Network`` + ``RemoteNode`` per node, loaded from the EDS) starts every
node with one NMT broadcast, then sends each its own GOTO target (20, 24, ... 64 deg). Each
node must report, in its own TPDOs, its own position reaching its own target, and twin values
(TPDO3: the twin's position and torque) that agree with it. Every wait is bounded; the child
processes end with SIGTERM and exit status 0.
"""

from __future__ import annotations

import itertools
import math
import os
import struct
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass

import can
import canopen
import pytest
from can.interfaces import virtual

from canutil import FrameLog
from sva.bus import Hub, open_bus
from sva.config.schema import ActuatorConfig
from sva.node.app import ActuatorNode
from sva.node.field import NodeSet
from sva.profile import Command
from sva.world import World

from .conftest import EDS, TpdoRecorder, poll_until, scaled
from .test_cross_process import _env

IDS = tuple(range(0x20, 0x2C))
#: Slow enough that 12 nodes keep up in one loop on a loaded machine; a stroke of 20..64 deg
#: then takes a few wall seconds.
SPEED = float(os.environ.get("SVA_HIL_FIELD_SPEED", "4"))
#: Wall seconds for all twelve to reach their targets (generous: the loop never skips steps,
#: so on a slow machine simulated time just runs slower).
STROKE_TIMEOUT = scaled(90.0)
START_TIMEOUT = scaled(30.0)
POSITION = (0x6103, 1)
POSITION_TWIN = (0x6103, 0x11)
TORQUE = (0x6105, 1)
TORQUE_TWIN = (0x6105, 0x11)
_channels = itertools.count()


def _target(node_id: int) -> float:
    return 20.0 + 4.0 * (node_id - IDS[0])


@dataclass
class Master:
    network: canopen.Network
    log: FrameLog
    remotes: dict[int, canopen.RemoteNode]
    tpdo: dict[int, TpdoRecorder]


def _master(bus: can.BusABC, ids: tuple[int, ...]) -> Master:
    log = FrameLog(timeout=START_TIMEOUT)
    network = canopen.Network(bus)
    network.listeners.append(log)
    network.NOTIFIER_CYCLE = 0.02
    network.connect()
    remotes, recorders = {}, {}
    for node_id in ids:
        remote = canopen.RemoteNode(node_id, canopen.import_od(str(EDS), node_id))
        network.add_node(remote)
        remote.sdo.RESPONSE_TIMEOUT = scaled(5.0)
        remote.tpdo.read(from_od=True)  # the EDS's default mapping: no SDO per PDO
        recorder = TpdoRecorder()
        for number in (1, 2, 3):
            recorder.attach(number, remote.tpdo[number])
        remotes[node_id], recorders[node_id] = remote, recorder
    return Master(network, log, remotes, recorders)


def _command_all_and_check(master: Master) -> dict[int, float]:
    """NMT start all, a GOTO each, every node at its own target; the settled positions."""
    for node_id in master.remotes:
        master.log.wait_count(0x700 + node_id, 1)  # boot-up (or a heartbeat): it is there
    master.network.send_message(0x000, bytes([0x01, 0x00]))  # NMT start, all nodes
    for node_id, remote in master.remotes.items():
        remote.sdo[0x2001].raw = _target(node_id)
    for remote in master.remotes.values():
        remote.sdo[0x2000].raw = int(Command.GOTO)
    settled = {}
    for node_id in master.remotes:
        rec, target = master.tpdo[node_id], _target(node_id)
        rec.wait(POSITION, lambda v, t=target: abs(float(v) - t) < 1.0, STROKE_TIMEOUT,
                 what=f"of 0x{node_id:02X} at {target}")
        # The twin follows the valve: its next TPDO3 agrees with the reported position.
        mark = rec.mark()
        rec.wait(POSITION_TWIN, lambda v, t=target: abs(float(v) - t) < 2.0,
                 scaled(10.0), since=mark, what=f"twin of 0x{node_id:02X} near {target}")
        settled[node_id] = float(rec.latest(POSITION))
        assert math.isfinite(float(rec.latest(TORQUE_TWIN)))
        assert math.isfinite(float(rec.latest(TORQUE)))
    # Each reports its own: the targets are 4 deg apart, the positions within 1 deg of theirs.
    for node_id, position in settled.items():
        nearest = min(IDS, key=lambda n: abs(_target(n) - position))
        assert nearest == node_id, (node_id, position)
    return settled


def test_twelve_nodes_in_one_process(request: pytest.FixtureRequest) -> None:
    channel = f"sva-hil-field-{next(_channels)}"
    field_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    field = NodeSet(field_bus)
    master: Master | None = None
    try:
        for n, node_id in enumerate(IDS):
            cfg = ActuatorConfig(seed=n + 1)
            field.add(ActuatorNode(field.port(), node_id, EDS, cfg, io=World(cfg),
                                   speed=SPEED, use_notifier=False, serial_number=0x100 + n))
        master = _master(master_bus, IDS)
        field.start()
        settled = _command_all_and_check(master)
        for node_id, position in settled.items():  # and the valve truly is there
            world = field.node(node_id).io
            assert isinstance(world, World)
            assert abs(world.truth().position - position) < 1.5
        assert not any(n.failed.is_set() for n in field)
        assert all(n.device.stats.handler_errors == 0 for n in field)
    finally:
        field.stop()
        if master is not None:
            master.network.disconnect()
        field_bus.shutdown()
        master_bus.shutdown()
    assert channel not in virtual.channels


@pytest.fixture
def hub() -> Iterator[Hub]:
    with Hub(port=0) as running:
        yield running


def _svanode(url: str, first: int, last: int, serial: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "sva.cli.svanode", "--bus", url,
         "--node-id", f"0x{first:02X}-0x{last:02X}", "--serial", str(serial),
         "--speed", str(SPEED), "--params", "none", "--lss-store", "none"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=_env())


def test_twelve_nodes_in_three_processes_on_a_hub(hub: Hub) -> None:
    procs: list[subprocess.Popen[str]] = []
    bus = open_bus(hub.url)
    master: Master | None = None
    try:
        master = _master(bus, IDS)
        for k in range(3):
            first = IDS[4 * k]
            procs.append(_svanode(hub.url, first, first + 3, 0x100 + 4 * k))
        settled = _command_all_and_check(master)
        assert sorted(settled) == list(IDS)
        poll_until(lambda: hub.client_count == 4, START_TIMEOUT, "4 hub clients")
    finally:
        if master is not None:
            master.network.disconnect()
        bus.shutdown()
        outputs = []
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
            try:
                out, err = proc.communicate(timeout=scaled(20.0))
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
            outputs.append((proc.returncode, out, err))
    for rc, out, err in outputs:
        assert rc == 0, (rc, out, err[-2000:])
        assert "svanode: 4 nodes 0x" in out, out
        assert "svanode: stopped 4 nodes after" in out, out


SET_A, SET_B = (0x20, 0x21, 0x22), (0x30, 0x31, 0x32)


def _small_set(bus: can.BusABC, ids: tuple[int, ...], serial: int, *,
               receive_filters: bool) -> NodeSet:
    field = NodeSet(bus, receive_filters=receive_filters)
    for n, node_id in enumerate(ids):
        cfg = ActuatorConfig(seed=serial + n)
        field.add(ActuatorNode(field.port(), node_id, EDS, cfg, io=World(cfg), speed=SPEED,
                               use_notifier=False, serial_number=serial + n))
    return field


def test_a_node_sets_hub_session_gets_its_nodes_frames_only(hub: Hub) -> None:
    """Set A filters its hub session to the union of its nodes' CAN-IDs; set B (another
    session, as another svanode process's) does not filter, so the hub's filtered frames are
    A's. A's nodes still get their SDO, NMT, SYNC, RPDO and a heartbeat they consume, the
    consumer configured by SDO while A runs (its filters follow); B's TPDOs never reach A."""
    a_bus, b_bus, m_bus = open_bus(hub.url), open_bus(hub.url), open_bus(hub.url)
    a = _small_set(a_bus, SET_A, 0x200, receive_filters=True)
    b = _small_set(b_bus, SET_B, 0x300, receive_filters=False)
    master: Master | None = None
    try:
        master = _master(m_bus, SET_A + SET_B)
        b.start()
        a.start()
        assert a.bus_filters, "set A filters its bus"
        poll_until(lambda: getattr(a_bus, "hub_filters_confirmed", 0) >= 1, START_TIMEOUT,
                   "the hub confirms set A's filters")
        for node_id in SET_A + SET_B:
            master.log.wait_count(0x700 + node_id, 1)
        filtered_before = hub.stats.frames_filtered
        mark = master.log.mark()
        master.network.send_message(0x000, bytes([0x01, 0x00]))  # NMT: every node starts
        poll_until(lambda: all(n.device.nmt_state == 0x05 for n in a), START_TIMEOUT,
                   "set A OPERATIONAL (NMT received)")
        b_tpdo1 = 0x180 + SET_B[0]
        master.log.wait_count(b_tpdo1, 20, since=mark)  # B's TPDOs are on the line
        assert hub.stats.frames_filtered - filtered_before >= 10  # not relayed to A
        remote = master.remotes[SET_A[1]]
        assert remote.sdo[0x1018][4].raw == 0x201  # SDO to a node of A: answered
        # A heartbeat consumer on A's first node for B's first node, set by SDO: a CAN-ID
        # A's filters did not have, so they must follow the write.
        changes = a.filter_changes
        master.remotes[SET_B[0]].sdo[0x1017].raw = 50  # B's node produces heartbeats
        master.remotes[SET_A[0]].sdo[0x1016][1].raw = (SET_B[0] << 16) | 2000
        assert a.filter_changes > changes
        consumer = a.node(SET_A[0]).device.heartbeat_consumer
        poll_until(lambda: consumer.remote_state(SET_B[0]) == 0x05, START_TIMEOUT,
                   "A's node hears B's node's heartbeat")
        # RPDO1 (command, target) to A's last node: the target object takes it.
        target = SET_A[2]
        master.network.send_message(0x200 + target, bytes([int(Command.GOTO)])
                                    + struct.pack("<f", 33.0))
        poll_until(lambda: abs(float(master.remotes[target].sdo[0x2001].raw) - 33.0) < 1e-6,
                   START_TIMEOUT, "the RPDO's target written")
        sync = a.node(SET_A[1]).device._sync
        before = sync.received
        master.network.send_message(0x080, b"")  # SYNC
        poll_until(lambda: sync.received > before, START_TIMEOUT, "SYNC received")
        assert a.unrouted_frames == 0  # nothing reached A that no node of A wanted
        assert b.unrouted_frames > 0  # (B, unfiltered, hears A's TPDOs and SDO traffic)
        assert not any(n.failed.is_set() for n in (*a, *b))
    finally:
        a.stop()
        b.stop()
        if master is not None:
            master.network.disconnect()
        for bus in (a_bus, b_bus, m_bus):
            bus.shutdown()
    assert a.bus_filters is None  # the bus's own filters back after the stop
