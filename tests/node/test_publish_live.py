"""A node that costs little: status objects served live, receive filters on the node's bus."""

from __future__ import annotations

import itertools
import struct
from collections.abc import Callable, Iterator

import can
import pytest

from canutil import FakeClock
from sva.node.app import ActuatorNode
from sva.node.dispatch import FrameDispatcher, ReceiveFilters
from sva.node.errors import NodeError
from sva.node.objects import Origin
from sva.node.od import default_eds_path
from sva.node.publish import CHANNEL_VALUES, PLAIN_VALUES
from sva.profile import ChannelStatus, Sva
from sva.world import World

from .conftest import NODE_ID, Rig, make_rig, wait_until

_n = itertools.count()


@pytest.fixture
def node_bus() -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=f"live-{next(_n)}")
    yield bus
    bus.shutdown()


def _f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def test_status_is_served_live_and_not_written_every_period(node_bus: can.BusABC) -> None:
    clock = FakeClock()
    node = ActuatorNode(node_bus, 0x20, default_eds_path(), io=World(), clock=clock)
    writes: list[tuple[int, int]] = []
    node.device._store.add_observer(
        lambda i, s, _v, origin: writes.append((i, s)) if origin == Origin.APPLICATION else None)
    node.device.start()
    try:
        for _ in range(50):  # at rest: the status changes every period (noise, estimators)
            assert node.step(clock.advance(node.firmware.dt))
        s = node.status
        # every status object reads as the last published status...
        for ch, get in CHANNEL_VALUES:
            assert node.device.get_value(*ch.value.key) == _f32(get(s))
        for obj, get in PLAIN_VALUES:
            expected = get(s)
            got = node.device.get_value(*obj.key)
            assert got == (_f32(expected) if isinstance(got, float) else expected)
        assert node.device.get_value(*Sva.LOOP_STEPS.key) == node.stats.steps
        # ...yet none of the ~55 was stored: 50 periods wrote (on change) a handful at most
        assert len(writes) < 10, writes
    finally:
        node.stop()


def test_live_values_refuse_writable_objects_and_can_be_dropped(rig: Rig) -> None:
    store = rig.device._store
    with pytest.raises(NodeError):
        store.set_live(*Sva.TARGET.key, lambda: 1.0)  # an SDO write would never read back
    key = Sva.POSITION.value.key
    rig.device.set_live_value(*key, lambda: 42.0)  # (no TPDO: the device is PRE-OPERATIONAL)
    assert struct.unpack("<f", rig.upload(*key)) == (42.0,)
    rig.device.set_live_value(*key, None)
    assert struct.unpack("<f", rig.upload(*key)) == (0.0,)  # the stored value again
    with pytest.raises(NodeError):
        rig.device.set_live_value(0x2FFF, 0, lambda: 0)


@pytest.fixture
def filtered(bus_factory: Callable[[], can.BusABC]) -> Iterator[Rig]:
    """A device whose bus is filtered to its own CAN-IDs (attached before it starts)."""
    for rig in make_rig(bus_factory, start=False):
        listener = rig.device.listener
        assert isinstance(listener, FrameDispatcher)
        filters = ReceiveFilters(rig.device.bus, listener)
        filters.attach()
        rig.device.start()
        rig.log.wait_count(0x700 + NODE_ID, 1)
        yield rig
        rig.device.stop()
        filters.detach()
        assert rig.device.bus.filters is None  # the bus's own (none) back


def _filter_ids(rig: Rig) -> set[int]:
    filters = rig.device.bus.filters
    assert filters is not None
    assert all(f["can_mask"] == 0x7FF and f.get("extended") is False for f in filters)
    return {f["can_id"] for f in filters}


def test_receive_filters_are_the_node_s_own_ids(filtered: Rig) -> None:
    rpdos = {0x200 + NODE_ID, 0x300 + NODE_ID, 0x400 + NODE_ID}
    tpdos = {0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID}  # remote requests (RTR)
    ids = _filter_ids(filtered)
    assert {0x000, 0x080, 0x600 + NODE_ID, 0x7E5} | tpdos <= ids
    assert ids - {0x000, 0x080, 0x600 + NODE_ID, 0x7E5} <= rpdos | tpdos | {0x500 + NODE_ID}
    assert 0x200 + NODE_ID in ids and 0x480 + NODE_ID not in ids  # TPDO4 is invalid


def test_receive_filters_follow_cob_id_changes(filtered: Rig) -> None:
    rig = filtered
    rpdo1 = 0x200 + NODE_ID
    assert rig.write_u32(0x1400, 1, rpdo1 | 0x80000000) is None  # RPDO1 invalid
    assert rpdo1 not in _filter_ids(rig)
    assert rig.write_u32(0x1400, 1, 0x210) is None  # valid again, on another CAN-ID
    assert 0x210 in _filter_ids(rig)
    assert rig.write_u32(0x1016, 1, (0x21 << 16) | 500) is None  # consume node 0x21's heartbeat
    assert 0x721 in _filter_ids(rig)
    assert rig.write_u32(0x1005, 0, 0x090) is None  # SYNC moved
    ids = _filter_ids(rig)
    assert 0x090 in ids and 0x080 not in ids


def test_filtered_frames_never_reach_the_node(filtered: Rig) -> None:
    rig = filtered
    before = rig.device.stats.frames_received
    rig.send(0x180 + NODE_ID + 1, b"\x00" * 8)  # a TPDO of another node: not ours
    rig.send(0x100, b"\x00" * 6)  # TIME: no service here consumes it
    rig.upload(0x1000)  # ours: received (and the barrier for the two before)
    wait_until(lambda: rig.device.stats.frames_received > before)
    assert rig.device.stats.frames_received == before + 1


def test_the_node_filters_its_bus_while_it_runs(node_bus: can.BusABC) -> None:
    node = ActuatorNode(node_bus, 0x20, default_eds_path(), io=World(), receive_filters=True)
    node.start(thread=False)
    try:
        filters = node_bus.filters
        assert filters is not None
        assert {0x000, 0x080, 0x620, 0x7E5, 0x220} <= {f["can_id"] for f in filters}
    finally:
        node.stop()
    assert node_bus.filters is None


def test_no_filters_unless_asked(rig: Rig) -> None:
    assert rig.device.bus.filters is None


def test_a_channel_status_follows_its_limits_at_once(node_bus: can.BusABC) -> None:
    """The status bytes keep the channel limits between reads (every TPDO comparison reads
    them): a new limit, written locally or by SDO, shows in the next read."""
    clock = FakeClock()
    node = ActuatorNode(node_bus, 0x20, default_eds_path(), io=World(), clock=clock)
    node.device.start()
    try:
        assert node.step(clock.advance(node.firmware.dt))
        ch = Sva.TORQUE_TWIN
        status = ch.status.key
        before = int(node.device.get_value(*status))
        assert not before & ChannelStatus.BELOW_LOWER
        value = float(node.device.get_value(*ch.value.key))
        node.device.set_value(*ch.lower_limit.key, value + 1.0)
        assert int(node.device.get_value(*status)) & ChannelStatus.BELOW_LOWER
        node.device._store.download(*ch.lower_limit.key, struct.pack("<f", value - 1.0),
                                    Origin.SDO)
        assert int(node.device.get_value(*status)) == before
    finally:
        node.stop()
