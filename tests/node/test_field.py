"""NodeSet: several actuator nodes on one bus, one receive path, one loop (sva.node.field)."""

from __future__ import annotations

import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can
import canopen
import pytest

from canutil import FakeClock, FrameLog
from sva.config.schema import ActuatorConfig
from sva.firmware.io import DriveCommand, Readings
from sva.node.app import ActuatorNode
from sva.node.field import NodeSet
from sva.profile import NmtState
from sva.world import World

from .conftest import EDS, TIMEOUT, wait_until

IDS = (0x21, 0x22, 0x23)


@dataclass
class FieldRig:
    field: NodeSet
    network: canopen.Network
    log: FrameLog
    clock: FakeClock
    remotes: dict[int, canopen.RemoteNode]

    def upload(self, node_id: int, index: int, subindex: int = 0) -> bytes:
        return bytes(self.remotes[node_id].sdo.upload(index, subindex))

    def download_u32(self, node_id: int, index: int, subindex: int, value: int) -> None:
        self.remotes[node_id].sdo.download(index, subindex, struct.pack("<L", value))


def _node(field: NodeSet, node_id: int, n: int, clock: Callable[[], float],
          **kwargs: object) -> ActuatorNode:
    cfg = ActuatorConfig(seed=n + 1)
    return ActuatorNode(field.port(), node_id, EDS, cfg, io=World(cfg), clock=clock,
                        use_notifier=False, serial_number=0x100 + n, **kwargs)  # type: ignore[arg-type]


@pytest.fixture
def field_rig(bus_factory: Callable[[], can.BusABC]) -> Iterator[FieldRig]:
    clock = FakeClock()
    field = NodeSet(bus_factory(), clock=clock)
    for n, node_id in enumerate(IDS):
        field.add(_node(field, node_id, n, clock))
    log = FrameLog()
    network = canopen.Network(bus_factory())
    network.listeners.append(log)
    network.NOTIFIER_CYCLE = 0.02
    network.connect()
    remotes = {}
    for node_id in IDS:
        remote = canopen.RemoteNode(node_id, canopen.import_od(str(EDS), node_id))
        remote.sdo.RESPONSE_TIMEOUT = TIMEOUT
        network.add_node(remote)
        remotes[node_id] = remote
    field.start(thread=False)
    try:
        for node_id in IDS:
            log.wait_count(0x700 + node_id, 1)  # each node's boot-up
        yield FieldRig(field, network, log, clock, remotes)
    finally:
        field.stop()
        network.disconnect()
        for node in field:
            assert node.device.stats.handler_errors == 0


def test_every_node_answers_for_itself(field_rig: FieldRig) -> None:
    for n, node_id in enumerate(IDS):
        assert struct.unpack("<L", field_rig.upload(node_id, 0x1018, 4))[0] == 0x100 + n
    assert len(field_rig.field) == 3
    assert field_rig.field.node(0x22).node_id == 0x22
    with pytest.raises(KeyError):
        field_rig.field.node(0x30)


def test_frames_reach_only_the_nodes_that_subscribed(field_rig: FieldRig) -> None:
    before = {n.node_id: n.device.stats.frames_received for n in field_rig.field}
    for _ in range(5):
        field_rig.upload(0x22, 0x1000)
    field_rig.network.send_message(0x123, b"\x01")  # nobody's COB-ID
    wait_until(lambda: field_rig.field.unrouted_frames == 1)
    after = {n.node_id: n.device.stats.frames_received for n in field_rig.field}
    assert after[0x22] - before[0x22] == 5
    assert after[0x21] == before[0x21] and after[0x23] == before[0x23]


def test_nmt_broadcast_reaches_every_node_and_addressed_nmt_one(field_rig: FieldRig) -> None:
    field_rig.network.send_message(0x000, bytes([0x01, 0x00]))  # start all
    wait_until(lambda: all(n.device.nmt_state == NmtState.OPERATIONAL for n in field_rig.field))
    field_rig.network.send_message(0x000, bytes([0x80, 0x22]))  # 0x22 to pre-operational
    wait_until(lambda: field_rig.field.node(0x22).device.nmt_state
               == NmtState.PRE_OPERATIONAL)
    assert field_rig.field.node(0x21).device.nmt_state == NmtState.OPERATIONAL
    assert field_rig.field.node(0x23).device.nmt_state == NmtState.OPERATIONAL


def test_nodes_of_a_set_hear_each_other(field_rig: FieldRig) -> None:
    """A node consuming a sibling's heartbeat gets it through the set (a bus object does not
    hand a frame back to its sender, the set's delivery does)."""
    field_rig.download_u32(0x21, 0x1016, 1, (0x23 << 16) | 2000)  # consume 0x23, 2 s
    field_rig.remotes[0x23].sdo.download(0x1017, 0, struct.pack("<H", 100))  # every 100 ms
    consumer = field_rig.field.node(0x21).device.heartbeat_consumer
    for _ in range(5):
        field_rig.field.step(field_rig.clock.advance(0.1))
    wait_until(lambda: consumer.remote_state(0x23) == 0x7F)
    assert field_rig.field.local_frames >= 1
    assert not consumer.any_timed_out


def test_step_steps_every_node_and_a_failing_node_fails_alone(field_rig: FieldRig,
                                                              caplog: pytest.LogCaptureFixture
                                                              ) -> None:
    field = field_rig.field
    assert field.step(field_rig.clock.advance(0.01)) == 3
    broken = field.node(0x22)

    def exchange(drive: DriveCommand, dt: float) -> Readings:
        raise RuntimeError("sensor bus dead")

    broken.io.exchange = exchange  # type: ignore[method-assign]
    assert field.step(field_rig.clock.advance(0.01)) == 2
    assert broken.failed.is_set() and not field.failed.is_set()
    assert field.step(field_rig.clock.advance(0.01)) == 2
    assert [n.stats.steps for n in field] == [3, 1, 3]
    assert "sensor bus dead" in caplog.text
    field_rig.log.wait_data(0x080 + 0x22, lambda d: d[:2] == b"\x00\x60")  # EMCY 0x6000
    summary = field.summary()
    assert summary["nodes"] == 3 and [r["failed"] for r in summary["per_node"]] == [
        False, True, False]


def test_add_refuses_what_cannot_join(bus_factory: Callable[[], can.BusABC]) -> None:
    clock = FakeClock()
    field = NodeSet(bus_factory(), clock=clock)
    field.add(_node(field, 0x21, 0, clock))
    with pytest.raises(ValueError, match="node-ID 0x21"):
        field.add(_node(field, 0x21, 1, clock))
    with pytest.raises(ValueError, match="serial number"):
        field.add(_node(field, 0x22, 0, clock))
    other = bus_factory()
    cfg = ActuatorConfig()
    with pytest.raises(ValueError, match="port"):
        field.add(ActuatorNode(other, 0x24, EDS, cfg, io=World(cfg), use_notifier=False))
    with pytest.raises(ValueError, match="use_notifier"):
        field.add(ActuatorNode(field.port(), 0x25, EDS, cfg, io=World(cfg),
                               serial_number=9))
    with pytest.raises(ValueError, match="same control period"):
        field.add(_node(field, 0x26, 6, clock, speed=2.0))
    assert [n.node_id for n in field] == [0x21]
    with pytest.raises(ValueError, match="at least one"):
        NodeSet(bus_factory()).start()


class _TickingClock:
    """A fake clock that moves ``tick`` on every reading, plus what the I/O spends."""

    def __init__(self, tick: float) -> None:
        self.now = 0.0
        self.tick = tick
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            self.now += self.tick
            return self.now

    def spend(self, seconds: float) -> None:
        with self._lock:
            self.now += seconds


class _CostlyWorld(World):
    def __init__(self, config: ActuatorConfig, clock: _TickingClock, cost: float) -> None:
        super().__init__(config)
        self._clock, self._cost = clock, cost

    def exchange(self, drive: DriveCommand, dt: float) -> Readings:
        self._clock.spend(self._cost)
        return super().exchange(drive, dt)


def _loop_field(bus: can.BusABC, cost: float) -> tuple[NodeSet, _TickingClock]:
    loop_clock = _TickingClock(0.001)
    device_clock = FakeClock()
    field = NodeSet(bus, clock=loop_clock, max_lag=0.1)
    for n, node_id in enumerate(IDS):
        cfg = ActuatorConfig(seed=n + 1)
        field.add(ActuatorNode(field.port(), node_id, EDS, cfg, clock=device_clock,
                               io=_CostlyWorld(cfg, loop_clock, cost), use_notifier=False,
                               serial_number=0x200 + n))
    return field, loop_clock


def test_one_loop_steps_every_node_each_period(bus_factory: Callable[[], can.BusABC]) -> None:
    field, _ = _loop_field(bus_factory(), cost=0.0)
    field.start(thread=False)
    try:
        field.run(duration=0.5)  # of the ticking clock: 50 periods of 10 ms
    finally:
        field.stop()
    steps = [n.stats.steps for n in field]
    assert len(set(steps)) == 1 and 45 <= steps[0] <= 51
    assert [n.stats.overruns for n in field] == [0, 0, 0]


def test_an_overloaded_loop_shows_on_the_last_nodes_first(
        bus_factory: Callable[[], can.BusABC], caplog: pytest.LogCaptureFixture) -> None:
    """Each node's I/O costs 5 ms of a 10 ms period: the first node still ends in time at the
    start, the last ones do not, and the loop, falling behind, resets its lag."""
    field, _ = _loop_field(bus_factory(), cost=0.005)
    field.start(thread=False)
    try:
        field.run(duration=2.0)
    finally:
        field.stop()
    first, _, last = field.nodes
    assert first.stats.steps == last.stats.steps > 0
    assert first.stats.overruns < last.stats.overruns == last.stats.steps
    assert first.stats.lag_resets == last.stats.lag_resets > 0
    assert "behind real time" in caplog.text
