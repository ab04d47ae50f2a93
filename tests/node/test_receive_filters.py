"""Receive filters of a node and of a node set: covering_filters never drops an identifier a
service needs, stays within the hub's filter count, and a NodeSet's bus follows its nodes."""

from __future__ import annotations

import random
from collections.abc import Callable, Iterable

import can
import pytest

from sva.bus.wire import MAX_FILTERS
from sva.config.schema import ActuatorConfig
from sva.node.app import ActuatorNode
from sva.node.dispatch import FILTER_LIMIT, covering_filters
from sva.node.field import NodeSet
from sva.world import World

from .conftest import EDS

ALL_IDS = range(0x800)


def matched(filters: list[dict] | None) -> set[int]:
    """The 11-bit data frames the filters let through, by python-can's own matching."""
    bus = can.Bus(interface="virtual", channel="sva-filter-matching", can_filters=filters)
    try:
        return {i for i in ALL_IDS
                if bus._matches_filters(can.Message(arbitration_id=i, is_extended_id=False))}
    finally:
        bus.shutdown()


def node_ids_of(nodes: Iterable[int]) -> set[int]:
    """What a set of SVA nodes subscribes: NMT, SYNC, LSS, a master heartbeat, and per node
    SDO, four RPDOs and four TPDOs that answer remote requests."""
    ids = {0x000, 0x080, 0x7E5, 0x701}
    for node in nodes:
        ids |= {0x600 + node, *(base + node for base in (0x200, 0x300, 0x400, 0x500)),
                *(base + node for base in (0x180, 0x280, 0x380, 0x480))}
    return ids


def test_the_limit_is_the_hubs() -> None:
    assert FILTER_LIMIT == MAX_FILTERS


def test_no_ids_no_filter() -> None:
    assert covering_filters([]) == []


@pytest.mark.parametrize("nodes", [range(0x20, 0x2C), range(0x21, 0x24), [5]])
def test_few_ids_are_filtered_exactly(nodes) -> None:
    ids = node_ids_of(nodes)
    filters = covering_filters(ids)
    assert filters is not None and len(filters) <= FILTER_LIMIT
    assert matched(filters) == ids
    assert all(f["extended"] is False for f in filters)


def test_a_full_network_fits_the_hub_and_misses_nothing() -> None:
    ids = node_ids_of(range(1, 128))
    filters = covering_filters(ids)
    assert filters is not None and len(filters) <= FILTER_LIMIT
    got = matched(filters)
    assert ids <= got
    assert len(got - ids) <= 16  # merged blocks add a few IDs (0x600, 0x200, ...), no more


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_scattered_ids_are_covered_within_the_limit(seed: int) -> None:
    rng = random.Random(seed)
    ids = set(rng.sample(ALL_IDS, 200))
    filters = covering_filters(ids)
    assert filters is not None and len(filters) <= FILTER_LIMIT
    assert ids <= matched(filters)


def test_too_scattered_ids_filter_nothing() -> None:
    ids = set(range(0, 0x800, 2))  # 1024 blocks no aggregation joins
    assert covering_filters(ids) is None
    assert covering_filters(ids, limit=8) is None


def _set(bus: can.BusABC, ids: Iterable[int]) -> NodeSet:
    field = NodeSet(bus, receive_filters=True, freeze_heap=False)
    for n, node_id in enumerate(ids):
        cfg = ActuatorConfig(seed=n + 1)
        field.add(ActuatorNode(field.port(), node_id, EDS, cfg, io=World(cfg),
                               use_notifier=False, serial_number=0x100 + n))
    return field


def _subscribed(field: NodeSet) -> set[int]:
    return set().union(*(node.device.listener.can_ids for node in field))  # type: ignore[attr-defined]


def test_a_sets_bus_takes_the_union_and_follows_every_node(
        bus_factory: Callable[[], can.BusABC]) -> None:
    bus = bus_factory()
    field = _set(bus, (0x21, 0x22, 0x23))
    assert bus.filters is None
    field.start(thread=False)
    try:
        assert bus.filters == field.bus_filters
        assert matched(field.bus_filters) == _subscribed(field)
        assert {0x621, 0x622, 0x623, 0x000, 0x080} <= matched(bus.filters)
        changes = field.filter_changes
        node = field.node(0x22)
        node.device.listener.subscribe(0x7AB, lambda *_: None)  # type: ignore[attr-defined]
        assert field.filter_changes == changes + 1
        assert 0x7AB in matched(bus.filters)
        assert matched(bus.filters) == _subscribed(field)
    finally:
        field.stop()
    assert bus.filters is None  # the bus's own filters back
    assert field.bus_filters is None


def test_a_set_without_receive_filters_leaves_its_bus_alone(
        bus_factory: Callable[[], can.BusABC]) -> None:
    bus = bus_factory()
    field = NodeSet(bus, freeze_heap=False)
    cfg = ActuatorConfig()
    field.add(ActuatorNode(field.port(), 0x21, EDS, cfg, io=World(cfg), use_notifier=False))
    with field:
        assert bus.filters is None
        assert field.bus_filters is None


def test_a_lone_node_sets_its_filters_once_at_start_and_gives_the_bus_back_at_stop() -> None:
    # each set_filters is a message to the hub on a hub session: one at start, with every
    # service's CAN-ID, not one per subscription the start makes
    calls: list[object] = []
    bus = can.Bus(interface="virtual", channel="filters-once", receive_own_messages=False)
    real = bus.set_filters

    def counting(filters: object = None) -> None:
        calls.append(filters)
        real(filters)  # type: ignore[arg-type]

    bus.set_filters = counting  # type: ignore[method-assign]
    try:
        node = ActuatorNode(bus, 0x20, EDS, io=World(), receive_filters=True)
        node.start(thread=False)
        try:
            assert len(calls) == 1
            ids = {f["can_id"] for f in calls[0]}  # type: ignore[attr-defined]
            assert {0x000, 0x620} <= ids  # NMT and the SDO server's request ID among them
        finally:
            node.stop()
        assert len(calls) == 2 and calls[1] is None  # the bus's own (none) back
    finally:
        bus.shutdown()
