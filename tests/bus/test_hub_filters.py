"""Receive filters on the hub side: ``set_filters()`` of a client reaches the hub (the
``set_filters`` extension of python-can-remote's protocol, sva.bus.wire), which from then on
relays to that client only the frames its filters match."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator

import can
import canopen
import pytest
from can_remote.server import RemoteServer

from sva.bus import Hub
from sva.bus.remote import HubClientBus, ReconnectingHubBus
from sva.bus.wire import MAX_FILTERS, BadMessage, HubLimits, parse_filters, parse_filters_message
from sva.bus.wiretime import Line
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.world import World

from .conftest import assert_nothing_more, drain, frame, recv_exactly
from .rawws import TEXT, RawClient, decode_frame

OpenClient = Callable[..., can.BusABC]
NODE_ID = 0x20


def _confirmed(bus: HubClientBus, count: int, timeout: float = 5.0) -> None:
    """Read ``bus`` until the hub confirmed ``count`` filter changes (the answer comes in
    with the frames, so it is read by recv)."""
    deadline = time.monotonic() + timeout
    while bus.hub_filters_confirmed < count:
        assert time.monotonic() < deadline, "the hub did not confirm the filters"
        bus.recv(0.05)


def _set_filters_text(filters: object) -> str:
    return json.dumps({"type": "set_filters", "payload": {"can_filters": filters}})


# -- the parser ---------------------------------------------------------------------------------
def test_filters_are_parsed_strictly() -> None:
    assert parse_filters(None) is None
    assert parse_filters([]) is None  # python-can: an empty list receives everything
    good = [{"can_id": 0x181, "can_mask": 0x7FF}, {"can_id": 1, "can_mask": 1, "extended": True}]
    assert parse_filters(good) == good
    for bad in (
        {"can_id": 1, "can_mask": 1},  # not a list
        [{"can_id": 1}],  # no mask
        [{"can_id": 1, "can_mask": 0x7FF, "rtr": True}],  # unknown field
        [{"can_id": True, "can_mask": 0x7FF}],  # bool is no integer
        [{"can_id": 1.0, "can_mask": 0x7FF}],
        [{"can_id": -1, "can_mask": 0x7FF}],
        [{"can_id": 1, "can_mask": 1 << 29}],  # wider than an extended identifier
        [{"can_id": 1, "can_mask": 1, "extended": 1}],
        ["0x181"],
        [{"can_id": i, "can_mask": 0x7FF} for i in range(MAX_FILTERS + 1)],
    ):
        with pytest.raises(BadMessage):
            parse_filters(bad)
    for payload in (None, [], {"filters": []}, {"can_filters": None, "x": 1}):
        with pytest.raises(BadMessage):
            parse_filters_message(payload)
    assert parse_filters_message({"can_filters": good[:1]}) == good[:1]
    with pytest.raises(ValueError):
        HubLimits(max_filters=0)


# -- the hub ------------------------------------------------------------------------------------
def test_set_filters_reaches_the_hub(hub: Hub, open_client: OpenClient) -> None:
    a = open_client(hub.url)
    b = open_client(hub.url)
    assert isinstance(a, HubClientBus)
    a.set_filters([{"can_id": 0x700, "can_mask": 0x780}])
    _confirmed(a, 1)
    for can_id in (0x181, 0x720, 0x201, 0x77F):
        b.send(frame(can_id))
    assert [m.arbitration_id for m in recv_exactly(a, 2)] == [0x720, 0x77F]
    assert_nothing_more(a)
    # The hub dropped the other two for a: python-can's filter in a's recv never saw them.
    assert hub.stats.frames_filtered == 2 and hub.stats.filter_changes == 1
    a.set_filters(None)  # every frame again
    _confirmed(a, 2)
    b.send(frame(0x181))
    assert recv_exactly(a, 1)[0].arbitration_id == 0x181
    assert hub.stats.frames_filtered == 2


def test_hub_filters_follow_python_can_semantics(hub: Hub, open_client: OpenClient) -> None:
    a = open_client(hub.url)
    b = open_client(hub.url)
    assert isinstance(a, HubClientBus)
    a.set_filters([{"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
                   {"can_id": 0x1ABCDE00, "can_mask": 0x1FFFFF00, "extended": True},
                   {"can_id": 0x7E5, "can_mask": 0x7FF}])  # no "extended": both kinds
    _confirmed(a, 1)
    sent = [(0x100, False), (0x100, True), (0x1ABCDE42, True), (0x1ABCDF42, True),
            (0x7E5, False), (0x7E5, True), (0x101, False)]
    for can_id, extended in sent:
        b.send(can.Message(arbitration_id=can_id, is_extended_id=extended))
    got = [(m.arbitration_id, m.is_extended_id) for m in recv_exactly(a, 4)]
    assert got == [(0x100, False), (0x1ABCDE42, True), (0x7E5, False), (0x7E5, True)]
    assert_nothing_more(a)
    assert hub.stats.frames_filtered == 3


def test_bad_set_filters_costs_only_itself(hub: Hub, open_client: OpenClient) -> None:
    raw = RawClient(hub.port, "can.json.v1")
    sender = open_client(hub.url)
    try:
        raw.send_text(_set_filters_text([{"can_id": 0x181, "can_mask": 0x7FF}]))
        answer = raw.recv_message(5.0)
        assert answer is not None and answer[0] == TEXT
        assert json.loads(answer[1]) == {"type": "filters_set", "payload": {"count": 1}}
        hostile = [
            _set_filters_text("all"),
            _set_filters_text([{"can_id": 1 << 40, "can_mask": 0x7FF}]),
            _set_filters_text([{"can_id": 1, "can_mask": 1}] * (MAX_FILTERS + 1)),
            json.dumps({"type": "set_filters", "payload": [1, 2]}),
            json.dumps({"type": "set_filters"}),
        ]
        for text in hostile:
            raw.send_text(text)
        replies = [json.loads(m[1]) for m in raw.sync(b"filters")]
        assert [r["type"] for r in replies] == ["error"] * len(hostile)
        assert any("at most" in r["payload"] for r in replies)
        assert hub.stats.bad_messages == len(hostile) and hub.stats.filter_changes == 1
        # The filters it had are still in force, and the client is still served.
        sender.send(frame(0x182))
        sender.send(frame(0x181, [7]))
        assert [decode_frame(m) for m in raw.recv_frames()] == [(0x181, False, False, b"\x07")]
        assert hub.client_count == 2
    finally:
        raw.close()


def test_bus_request_filters_are_checked_and_filter_on_the_hub(
        hub: Hub, open_client: OpenClient) -> None:
    # A stock python-can-remote client: filters in the bus request only, no set_filters.
    stock = can.Bus(interface="remote", channel=hub.url,
                    can_filters=[{"can_id": 0x181, "can_mask": 0x7FF}])
    try:
        sender = open_client(hub.url)
        sender.send(frame(0x182))
        sender.send(frame(0x181, [1]))
        msg = stock.recv(5.0)
        assert msg is not None and msg.arbitration_id == 0x181
        assert hub.stats.frames_filtered == 1  # the hub, not the client, dropped 0x182
    finally:
        stock.shutdown()
    too_many = [{"can_id": i, "can_mask": 0x7FF} for i in range(MAX_FILTERS + 1)]
    raw = RawClient(hub.port, bus_request=False)
    try:
        raw.send_text(json.dumps({"type": "bus_request",
                                  "payload": {"config": {"can_filters": too_many}}}))
        assert raw.wait_closed() == 1002
    finally:
        raw.close()


def test_client_with_more_filters_than_a_hub_holds_filters_itself(
        hub: Hub, open_client: OpenClient) -> None:
    many = [{"can_id": i, "can_mask": 0x7FF} for i in range(0x100, 0x100 + MAX_FILTERS + 8)]
    a = open_client(hub.url, can_filters=many)  # opened with them: not refused
    b = open_client(hub.url)
    assert isinstance(a, HubClientBus)
    a.set_filters(many[:-1])
    _confirmed(a, 1)  # sent as "no filter", which the hub takes
    b.send(frame(0x0FF))
    b.send(frame(0x101))
    assert [m.arbitration_id for m in recv_exactly(a, 1)] == [0x101]  # python-can filtered
    assert hub.stats.bad_messages == 0 and hub.stats.frames_filtered == 0


def test_reconnecting_bus_sends_its_filters_and_keeps_them(open_client: OpenClient) -> None:
    with Hub(port=0) as hub:
        port = hub.port
        a = ReconnectingHubBus(hub.url)
        b = open_client(hub.url)
        try:
            a.set_filters([{"can_id": 0x720, "can_mask": 0x7FF}])
            b.send(frame(0x181))
            b.send(frame(0x720))
            assert [m.arbitration_id for m in recv_exactly(a, 1)] == [0x720]
            _wait(lambda: hub.stats.filter_changes == 1)
            hub.stop()
            _wait(lambda: _reads(a) and not a.connected)  # a read notices the loss
            with Hub(port=port) as again:
                _wait(lambda: _reads(a) and a.connected, timeout=10.0)
                c = open_client(again.url)
                c.send(frame(0x181))
                c.send(frame(0x720, [2]))
                assert [m.arbitration_id for m in recv_exactly(a, 1)] == [0x720]
                # Opened with the filters in force: the new hub filtered, no change sent.
                assert again.stats.frames_filtered == 1
        finally:
            a.shutdown()


def test_stock_server_ignores_set_filters_and_the_client_still_filters() -> None:
    server = RemoteServer(host="127.0.0.1", port=0, channel="stock-filters",
                          interface="virtual")
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05},
                              daemon=True)
    thread.start()
    url = f"ws://127.0.0.1:{server.server_address[1]}/"
    a = HubClientBus(url)
    b = HubClientBus(url)
    try:
        a.set_filters([{"can_id": 0x181, "can_mask": 0x7FF}])
        b.send(frame(0x182))
        b.send(frame(0x181, [3]))
        assert [m.arbitration_id for m in recv_exactly(a, 1)] == [0x181]
        assert a.hub_filters_confirmed == 0 and a.hub_filter_changes == 1
    finally:
        a.shutdown()
        b.shutdown()
        server.shutdown()
        server.server_close()
        thread.join(5)


def _reads(bus: can.BusABC) -> bool:
    bus.recv(0.05)
    return True


def _wait(predicate: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)  # a poll with a deadline


# -- a node on the hub --------------------------------------------------------------------------
@pytest.fixture
def node_on_hub(hub: Hub) -> Iterator[tuple[canopen.RemoteNode, HubClientBus]]:
    """An ActuatorNode with receive filters on its own hub session; a master on another."""
    bus = HubClientBus(hub.url)
    node = ActuatorNode(bus, NODE_ID, default_eds_path(), io=World(), receive_filters=True)
    net = canopen.Network()
    net.connect(interface="remote", channel=hub.url)
    try:
        node.start()
        remote = net.add_node(NODE_ID, str(default_eds_path()))
        remote.sdo.RESPONSE_TIMEOUT = 5.0
        yield remote, bus
    finally:
        node.stop()
        net.disconnect()
        bus.shutdown()


def test_node_filters_on_the_hub_follow_cob_id_changes(
        hub: Hub, node_on_hub: tuple[canopen.RemoteNode, HubClientBus]) -> None:
    remote, bus = node_on_hub
    rpdo1 = 0x200 + NODE_ID
    _wait(lambda: bus.hub_filter_changes >= 1 and hub.stats.filter_changes
          == bus.hub_filter_changes)
    filtered = hub.stats.frames_filtered

    def relayed_to_node(can_id: int) -> bool:
        """Send one frame from the master, then an SDO read as a barrier (the hub fans a
        client's frames out in order): was the frame relayed to the node's session?"""
        before = hub.stats.frames_filtered
        remote.network.send_message(can_id, b"\x00" * 8)
        remote.sdo.upload(0x1000, 0)
        return hub.stats.frames_filtered == before

    assert relayed_to_node(rpdo1)
    assert not relayed_to_node(0x100)  # TIME: nothing on the node consumes it
    assert not relayed_to_node(0x181)  # another node's TPDO1
    changes = bus.hub_filter_changes
    remote.sdo.download(0x1400, 1, (rpdo1 | 0x80000000).to_bytes(4, "little"))  # RPDO1 off
    _wait(lambda: bus.hub_filter_changes > changes)
    _wait(lambda: hub.stats.filter_changes == bus.hub_filter_changes)
    assert not relayed_to_node(rpdo1)  # the hub no longer sends it to the node
    remote.sdo.download(0x1400, 1, (0x210).to_bytes(4, "little"))  # on another CAN-ID
    _wait(lambda: hub.stats.filter_changes == bus.hub_filter_changes)
    assert relayed_to_node(0x210)
    assert not relayed_to_node(rpdo1)
    assert hub.stats.frames_filtered > filtered


def test_filters_apply_to_frames_the_modelled_line_delivers() -> None:
    """With wire time the fan-out happens when a frame's transmission ends (fake clock): the
    filters are applied there too, and a filtered frame still took its time on the line."""
    now = [0.0]
    hub = Hub(line=Line(50_000), line_clock=lambda: now[0])
    sender, wants, everything = (hub.open_local_bus() for _ in range(3))
    try:
        wants.set_filters([{"can_id": 0x701, "can_mask": 0x7FF}])
        for can_id in (0x181, 0x701):
            sender.send(frame(can_id, [1]))
        now[0] = 1.0
        assert hub.pump_line() == 2
        assert [m.arbitration_id for m in drain(wants)] == [0x701]
        assert [m.arbitration_id for m in drain(everything)] == [0x181, 0x701]
        st = hub.line_stats()
        assert st is not None and st.frames == 2
        assert hub.stats.frames_filtered == 1 and hub.stats.frames_out == 3
    finally:
        for bus in (sender, wants, everything):
            bus.shutdown()
