"""NodeSet: several actuator nodes on one bus, one receive path, one loop (sva.node.field)."""

from __future__ import annotations

import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import pytest

from canutil import FakeClock, FrameLog
from sva.cli import svanode
from sva.config.field import load_field, node_range
from sva.config.loader import ConfigError
from sva.config.schema import ActuatorConfig, LoadParams
from sva.firmware.io import DriveCommand, Readings
from sva.node.app import ActuatorNode
from sva.node.field import NodeSet
from sva.profile import FaultKind, NmtState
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


def test_a_moved_cob_id_is_routed_to_its_node_and_the_old_one_no_more(
        field_rig: FieldRig) -> None:
    """The set routes by a table kept in step with every node's subscriptions: after an SDO
    moves node 0x22's RPDO1 to another CAN-ID, frames on the new ID reach that node only, and
    frames on the old one reach nobody."""
    node = field_rig.field.node(0x22)
    field_rig.download_u32(0x22, 0x1400, 1, 0x80000000 | 0x222)  # RPDO1 off
    field_rig.download_u32(0x22, 0x1400, 1, 0x3A5)  # on again, on a free CAN-ID
    before = {n.node_id: n.device.stats.frames_received for n in field_rig.field}
    field_rig.network.send_message(0x222, b"\x00")  # its old COB-ID
    wait_until(lambda: field_rig.field.unrouted_frames == 1)
    field_rig.network.send_message(0x3A5, b"\x00")
    wait_until(lambda: node.device.stats.frames_received == before[0x22] + 1)
    after = {n.node_id: n.device.stats.frames_received for n in field_rig.field}
    assert after[0x21] == before[0x21] and after[0x23] == before[0x23]
    assert field_rig.field.unrouted_frames == 1


def test_a_stopped_set_routes_nothing_leaves_no_hook_and_routes_again_when_restarted(
        bus_factory: Callable[[], can.BusABC]) -> None:
    clock = FakeClock()
    field = NodeSet(bus_factory(), clock=clock)
    for n, node_id in enumerate(IDS[:2]):
        field.add(_node(field, node_id, n, clock))
    field.start(thread=False)
    assert 0x600 + 0x21 in field._routes  # its SDO server
    field.stop()
    assert field._routes == {}
    assert all(n.device.listener.on_change is None for n in field)
    field.start(thread=False)  # a set started again routes again
    try:
        assert field._routes[0x600 + 0x22] == (field.node(0x22),)
    finally:
        field.stop()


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


def test_each_node_of_a_set_keeps_its_own_parameter_file(
        bus_factory: Callable[[], can.BusABC], tmp_path: Path) -> None:
    """A save (0x1010) on one node writes its file only; the next set restores it there."""
    def build() -> NodeSet:
        clock = FakeClock()
        field = NodeSet(bus_factory(), clock=clock)
        for n, node_id in enumerate(IDS[:2]):
            field.add(_node(field, node_id, n, clock,
                            parameter_file=tmp_path / f"node-0x{node_id:02X}.json"))
        return field

    field = build()
    network = canopen.Network(bus_factory())
    network.connect()
    remote = canopen.RemoteNode(0x22, canopen.import_od(str(EDS), 0x22))
    remote.sdo.RESPONSE_TIMEOUT = TIMEOUT
    network.add_node(remote)
    field.start(thread=False)
    try:
        remote.sdo.download(0x1017, 0, struct.pack("<H", 321))
        remote.sdo.download(0x1010, 1, struct.pack("<L", 0x65766173))  # "save"
    finally:
        field.stop()
        network.disconnect()
    assert (tmp_path / "node-0x22.json").exists()
    assert not (tmp_path / "node-0x21.json").exists()
    again = build()
    assert again.node(0x22).device.get_value(0x1017) == 321
    assert again.node(0x21).device.get_value(0x1017) != 321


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


# -- field files (sva.config.field) -------------------------------------------------------------
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "field-tree.yaml"


def test_the_example_field_file_loads_with_merged_configurations() -> None:
    spec = load_field(EXAMPLE)
    assert [n.node_id for n in spec.nodes] == list(range(0x20, 0x2C))
    assert spec.name == "tree-1" and spec.nodes[0].tag == "PMV"
    xov, pcv, miv = spec.nodes[4], spec.nodes[8], spec.nodes[10]
    assert xov.actuator.plant.load.coulomb == 220.0
    assert xov.actuator.plant.load.viscous == LoadParams().viscous  # merged, not replaced
    assert pcv.actuator.plant.pump.eta_ref == 0.80
    assert [(f.sensor, f.kind, f.value) for f in miv.faults] == [("position", FaultKind.BIAS,
                                                                   2.0)]
    assert [n.actuator.seed for n in spec.nodes] == list(range(1, 13))  # own noise each
    assert spec.nodes[-1].start_off and not spec.nodes[0].start_off


def test_defaults_a_config_file_and_overrides_merge_in_that_order(tmp_path: Path) -> None:
    (tmp_path / "slow.yaml").write_text("controller: {max_speed_rpm: 1500.0, "
                                        "creep_speed_rpm: 800.0}\nseed: 40\n")
    path = tmp_path / "f.yaml"
    path.write_text(
        "defaults: {controller: {max_speed_rpm: 2000.0, slow_zone_deg: 4.0}}\n"
        "nodes:\n"
        "  - {node_id: 1}\n"
        "  - {node_id: 2, config: slow.yaml}\n"
        "  - {node_id: 3, config: slow.yaml, actuator: {seed: 7, controller: "
        "{creep_speed_rpm: 950.0}}}\n")
    a, b, c = load_field(path).nodes
    assert (a.actuator.controller.max_speed_rpm, a.actuator.controller.slow_zone_deg) == (
        2000.0, 4.0)
    assert (b.actuator.controller.max_speed_rpm, b.actuator.controller.slow_zone_deg,
            b.actuator.seed) == (1500.0, 4.0, 41)  # the file's seed, plus the index
    assert c.actuator.controller.creep_speed_rpm == 950.0
    assert c.actuator.controller.max_speed_rpm == 1500.0 and c.actuator.seed == 7


@pytest.mark.parametrize(("text", "message"), [
    ("nodes: []\n", "at least one node"),
    ("nodes:\n  - {node_id: 1}\n  - {node_id: 1}\n", "two nodes have node_id 0x1"),
    ("nodes:\n  - {node_id: 1, tag: A}\n  - {node_id: 2, tag: A}\n", "two nodes have tag 'A'"),
    ("nodes:\n  - {node_id: 1, serial: 5}\n  - {node_id: 2, serial: 5}\n", "serial 0x5"),
    ("nodes:\n  - {node_id: 128}\n", "node_id must be 1..127"),
    ("nodes:\n  - {node_id: 1, colour: red}\n", ":2: nodes[0].colour: unknown key"),
    ("nodes:\n  - node_id: 1\n    actuator: {plant: {pump: {eta_ref: 2.0}}}\n",
     "nodes[0].actuator.plant.pump"),
    ("nodes:\n  - node_id: 1\n    faults: [{sensor: nose, kind: BIAS}]\n", "'nose' is not one"),
    ("nodes:\n  - node_id: 1\n    faults: [{sensor: torque, kind: NONE}]\n", "injects nothing"),
    ("defaults: 3\nnodes:\n  - {node_id: 1}\n", "defaults: expected a mapping"),
    ("- 1\n", "a mapping with a 'nodes' list"),
])
def test_a_bad_field_file_is_refused_naming_the_place(tmp_path: Path, text: str,
                                                      message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_field(path)
    assert message in str(exc.value) and str(path) in str(exc.value)


def test_node_ranges() -> None:
    spec = node_range(0x20, 0x23, ActuatorConfig(seed=10))
    assert [(n.node_id, n.actuator.seed) for n in spec.nodes] == [
        (0x20, 10), (0x21, 11), (0x22, 12), (0x23, 13)]
    for first, last in ((0x23, 0x20), (0, 3), (1, 128)):
        with pytest.raises(ValueError, match="range"):
            node_range(first, last)


# -- svanode with a node set --------------------------------------------------------------------
def test_svanode_runs_a_field_file_in_one_process(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], restored_logging: None) -> None:
    path = tmp_path / "f.yaml"
    path.write_text("name: pair\nnodes:\n  - {node_id: 0x30, tag: A}\n"
                    "  - {node_id: 0x31, tag: B, serial: 0x77}\n")
    rc = svanode.main(["--bus", "virtual:sva-test-field-cli", "--field", str(path),
                       "--duration", "0.3", "--params", str(tmp_path),
                       "--lss-store", "none", "-q"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "svanode: 2 nodes 0x30..0x31 (A, B) field 'pair' on" in out
    assert "svanode: stopped 2 nodes after" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["--node-id", "0x30-0x20"], "must not be above"),
    (["--node-id", "0x20-0x80"], "out of range"),
    (["--node-id", "0x20-0x21", "--field", "x.yaml"], "not both"),
])
def test_svanode_refuses_bad_node_sets(
        argv: list[str], message: str, capsys: pytest.CaptureFixture[str],
        restored_logging: None) -> None:
    with pytest.raises(SystemExit) as exc:
        svanode.main(["--bus", "virtual:sva-test-field-bad", *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_svanode_wants_a_directory_for_the_files_of_several_nodes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], restored_logging: None) -> None:
    a_file = tmp_path / "params.json"
    a_file.write_text("{}")
    with pytest.raises(SystemExit):
        svanode.main(["--bus", "virtual:sva-test-field-dir", "--node-id", "0x20-0x21",
                      "--params", str(a_file)])
    assert "is a directory (one file per node)" in capsys.readouterr().err
    missing = tmp_path / "none.yaml"
    assert svanode.main(["--bus", "virtual:sva-test-field-dir", "--field", str(missing)]) == 2
    assert "cannot read" in capsys.readouterr().err
