"""The hub against hostile and broken clients (issue 7, items 8-10): every field is checked,
a bad message costs only that message (or that client), sizes, queues, periodic tasks and
clients are bounded."""

from __future__ import annotations

import json
import resource
import struct
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

from sva.bus import Hub, HubLimits, open_bus
from sva.bus.wire import BadMessage, parse_binary_frame, parse_json_frame, unmask

from .conftest import assert_nothing_more, frame, recv_exactly
from .rawws import (
    BINARY,
    CLOSE,
    PING,
    TEXT,
    RawClient,
    binary_frame_message,
    decode_frame,
    json_frame_message,
    ws_frame,
)

OpenClient = Callable[..., can.BusABC]

#: Text messages that python-can-remote 0.3.0 turned into frames (or crashed on).
HOSTILE_TEXT = [
    json_frame_message(2**32, [1]),  # kills every binary receiver's sender thread in 0.3.0
    json_frame_message(-1, [1]),
    json_frame_message(0x800, [1]),  # an 11-bit identifier of 12 bits
    json_frame_message(0x20000000, [1], is_extended_id=True),
    json_frame_message(0x100, [0] * 8, dlc=300),
    json_frame_message(0x100, [0] * 4096, dlc=4096),
    json_frame_message(0x100, [0] * 8, dlc=7),
    json_frame_message(0x100, [256]),
    json_frame_message(0x100, [-1]),
    json_frame_message(0x100, [1.5]),
    json_frame_message(0x100, [1], is_extended_id="yes"),
    json_frame_message(0x100, [1], timestamp="now"),
    json_frame_message(0x100, [1], is_remote_frame=True),
    json_frame_message(0x100, [1] * 12, is_fd=False, dlc=12),
    json_frame_message(0x100, [1] * 9, is_fd=True, dlc=9),
    json_frame_message(0x100, [1], bitrate_switch=True),
    json_frame_message(True, [1]),  # type: ignore[arg-type]
    json_frame_message(1e3, [1]),  # type: ignore[arg-type]
    json_frame_message(0x100, [1], channel="x"),
    '{"type": "message", "payload": []}',
    '{"type": "message"}',
    '{"type": "message", "payload": {"arbitration_id": 1, "data": "abc"}}',
    '{"type": "message", "payload": {"arbitration_id": 1, "dlc": 1e400, "data": [1]}}',
    '{"type": "message", "payload": {"arbitration_id": ' + "9" * 4000 + "}}",
    "not json",
    "[1, 2, 3]",
    '{"type": 5}',
    '{"payload": {}}',
    '{"type": "bus_request", "payload": {}}',
    "[" * 20000,  # nesting deeper than the JSON decoder's recursion
    '{"type": "periodic_start", "payload": {"msg": {"arbitration_id": 4294967296}, '
    '"period": 1}}',
    '{"type": "periodic_start", "payload": "x"}',
    '{"type": "periodic_stop", "payload": 12}',
    '{"type": "periodic_stop", "payload": [1]}',
]
HOSTILE_BINARY = [
    binary_frame_message(0xFFFFFFFF, b"\x01"),
    binary_frame_message(0x800, b"\x01"),
    binary_frame_message(0x100, bytes(8), dlc=255),
    binary_frame_message(0x100, bytes(100), dlc=100),
    binary_frame_message(0x100, bytes(2), dlc=8),
    binary_frame_message(0x100, b"\x01", flags=0x40),  # unknown flag
    binary_frame_message(0x100, b"\x01", flags=0x2),  # remote frame with data
    binary_frame_message(0x100, b"\x01", flags=0x6),  # remote and error frame
    b"\x01\x00\x00",  # too short for the header
    b"\x02" + bytes(20),  # unknown message type
    b"",
]


def _relayed(raw: RawClient, timeout: float = 0.3) -> list[tuple[int, bool, bool, bytes]]:
    return [decode_frame(m) for m in raw.recv_frames(timeout)]


def _errors(raw: RawClient, count: int) -> list[str]:
    got = []
    for _ in range(count):
        message = raw.recv_message(5.0)
        assert message is not None, f"only {len(got)} of {count} error replies"
        event = json.loads(message[1])
        assert event["type"] == "error", event
        got.append(event["payload"])
    return got


def test_bad_fields_cost_only_that_message(hub: Hub, open_client: OpenClient) -> None:
    binary_bus = open_client(hub.url)  # HubClientBus: binary protocol
    binary_raw = RawClient(hub.port)
    json_raw = RawClient(hub.port, "can.json.v1")
    hostile = RawClient(hub.port, "can.json.v1")
    sender = open_client(hub.url)
    try:
        for text in HOSTILE_TEXT:
            hostile.send_text(text)
        for data in HOSTILE_BINARY:
            hostile.send_binary(data)
        errors = _errors(hostile, len(HOSTILE_TEXT) + len(HOSTILE_BINARY))
        assert any("identifier 0x100000000 out of range" in e for e in errors)
        assert any("DLC 300" in e for e in errors)
        assert hub.stats.bad_messages == len(errors)
        assert hub.stats.frames_in == 0
        # Every receiver is alive and got nothing of it; the hostile client is still served.
        sender.send(frame(0x181, [1, 2]))
        hostile.send_text(json_frame_message(0x182, [3]))
        # (Two senders: the hub keeps each one's order, not an order between them.)
        want = [(0x181, False, False, b"\x01\x02"), (0x182, False, False, b"\x03")]
        for raw in (binary_raw, json_raw):
            assert sorted(_relayed(raw)) == want
        got = recv_exactly(binary_bus, 2)
        assert sorted((m.arbitration_id, bytes(m.data)) for m in got) == [
            (0x181, b"\x01\x02"),
            (0x182, b"\x03"),
        ]
        assert_nothing_more(binary_bus)
        assert hub.client_count == 5
        assert all(t.is_alive() for t in threading.enumerate() if t.name.startswith("sva-hub"))
    finally:
        for raw in (binary_raw, json_raw, hostile):
            raw.close()


def test_every_valid_frame_kind_still_passes(hub: Hub, open_client: OpenClient) -> None:
    receiver = open_client(hub.url)
    client = RawClient(hub.port, "can.json.v1")
    try:
        client.send_text(json_frame_message(0x7FF, list(range(8))))
        client.send_text(json_frame_message(0x1FFFFFFF, [], is_extended_id=True))
        client.send_text(json_frame_message(0x601, [], is_remote_frame=True, dlc=8))
        client.send_text(json_frame_message(0x123, [7] * 12, is_fd=True, bitrate_switch=True))
        client.send_binary(binary_frame_message(0x000, b""))
        client.send_binary(binary_frame_message(0x602, b"", dlc=4, flags=0x2))
        got = recv_exactly(receiver, 6)
        assert [m.arbitration_id for m in got] == [0x7FF, 0x1FFFFFFF, 0x601, 0x123, 0, 0x602]
        assert got[2].is_remote_frame and got[2].dlc == 8
        assert got[3].is_fd and got[3].bitrate_switch and len(got[3].data) == 12
        assert hub.stats.bad_messages == 0
    finally:
        client.close()


def test_parsers_refuse_what_check_frame_refuses() -> None:
    with pytest.raises(BadMessage, match="out of range"):
        parse_json_frame({"arbitration_id": 2**32, "data": []})
    with pytest.raises(BadMessage, match="unknown frame fields"):
        parse_json_frame({"arbitration_id": 1, "check": True})
    with pytest.raises(BadMessage, match="too short"):
        parse_binary_frame(bytearray(b"\x01\x00"))
    msg = parse_binary_frame(bytearray(binary_frame_message(0x1ABCDEF, b"\x01", flags=0x1)))
    assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data)) == (0x1ABCDEF, True, b"\x01")
    data = bytearray(range(13))
    assert unmask(unmask(data, b"\x01\x02\x03\x04"), b"\x01\x02\x03\x04") == data
    zeros = bytearray(5)
    assert unmask(zeros, b"\x0a\x0b\x0c\x0d") == b"\x0a\x0b\x0c\x0d\x0a"


# -- item 9: sizes --------------------------------------------------------------------------


@pytest.mark.parametrize("claimed", [2**30, 2**40, 2**63 - 1])
def test_huge_frame_header_is_refused_before_allocating(hub: Hub, claimed: int) -> None:
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    hostile = RawClient(hub.port)
    try:
        hostile.send_raw(ws_frame(BINARY, b"", length=claimed))  # header only, no payload
        assert hostile.wait_closed() == 1009
    finally:
        hostile.close()
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_before) / 1024
    assert grown_mib < 100, f"peak RSS grew {grown_mib:.0f} MiB on a {claimed}-byte claim"
    assert hub.stats.protocol_violations == 1


def test_message_size_limit_counts_fragments_and_is_an_option(open_client: OpenClient) -> None:
    with Hub(limits=HubLimits(max_message=2048), close_timeout=0.2) as hub:
        receiver = open_client(hub.url)
        ok = RawClient(hub.port, "can.json.v1")
        big = RawClient(hub.port)
        try:
            text = json_frame_message(0x100, [1]).encode()
            # A valid message in three fragments, a ping between them: reassembled, relayed.
            ok.send_raw(ws_frame(TEXT, text[:10], fin=False))
            ok.send_raw(ws_frame(PING, b"hi"))
            ok.send_raw(ws_frame(0x0, text[10:20], fin=False))
            ok.send_raw(ws_frame(0x0, text[20:]))
            assert recv_exactly(receiver, 1)[0].arbitration_id == 0x100
            # 1500 + 1500 bytes of fragments: over 2048 in all, though each fits.
            big.send_raw(ws_frame(BINARY, bytes(1500), fin=False))
            big.send_raw(ws_frame(0x0, bytes(1500)))
            assert big.wait_closed() == 1009
            ok.send_text(json_frame_message(0x101, [2]))
            assert recv_exactly(receiver, 1)[0].arbitration_id == 0x101
        finally:
            ok.close()
            big.close()


@pytest.mark.parametrize(
    ("raw_frame", "code"),
    [
        (ws_frame(BINARY, b"\x01", masked=False), 1002),  # clients must mask
        (ws_frame(BINARY, b"\x01", rsv=1), 1002),
        (ws_frame(PING, bytes(126)), 1002),  # control frames are at most 125 bytes
        (ws_frame(0x0, b"\x01"), 1002),  # continuation of nothing
        (ws_frame(0x3, b"\x01"), 1002),  # reserved opcode
        (ws_frame(TEXT, b"\xff\xfe"), 1007),  # not UTF-8
        (ws_frame(CLOSE, b"\x03\xe8\xff"), 1000),  # a close (reason not UTF-8) is answered
    ],
)
def test_framing_errors_end_only_that_client(
    hub: Hub, open_client: OpenClient, raw_frame: bytes, code: int
) -> None:
    a, b = open_client(hub.url), open_client(hub.url)
    hostile = RawClient(hub.port)
    try:
        hostile.send_raw(raw_frame)
        assert hostile.wait_closed() == code
    finally:
        hostile.close()
    a.send(frame(0x55))
    assert recv_exactly(b, 1)[0].arbitration_id == 0x55


# -- item 10: queues, periodic tasks, clients ------------------------------------------------


@pytest.fixture
def small_hub() -> Iterator[Hub]:
    limits = HubLimits(queue_size=500, max_periodic=3, min_period=0.05, max_clients=4)
    with Hub(limits=limits, close_timeout=0.2) as hub:
        yield hub


def test_client_that_never_reads_is_dropped_not_the_hub(
    small_hub: Hub, open_client: OpenClient
) -> None:
    hub = small_hub
    stuck = RawClient(hub.port, rcvbuf=4096)  # connects, never reads a frame
    reader = open_client(hub.url)
    sender = open_client(hub.url)
    sent = 0
    try:
        # Batches, each read by the reader before the next: the reader keeps up, the stuck
        # client's socket and then its queue fill. Bounded: 400 batches at most.
        for _ in range(400):
            for _ in range(100):
                sender.send(frame(0x181, sent.to_bytes(4, "big") + bytes(4)))
                sent += 1
            got = recv_exactly(reader, 100)
            assert [int.from_bytes(m.data[:4], "big") for m in got] == list(range(sent - 100, sent))
            if hub.stats.slow_clients_dropped:
                break
        assert hub.stats.slow_clients_dropped == 1, f"not dropped after {sent} frames"
        deadline = time.monotonic() + 5
        while hub.client_count != 2:
            assert time.monotonic() < deadline, "the stuck client's session did not end"
            time.sleep(0.02)
        sender.send(frame(0x182))  # the others go on
        assert recv_exactly(reader, 1)[0].arbitration_id == 0x182
    finally:
        stuck.sock.close()


def test_periodic_tasks_are_bounded(small_hub: Hub, open_client: OpenClient) -> None:
    hub = small_hub
    receiver = open_client(hub.url)
    client = RawClient(hub.port, "can.json.v1")

    def start(can_id: int, period: object) -> None:
        msg = {"arbitration_id": can_id, "is_extended_id": False, "dlc": 1, "data": [1]}
        client.send_text(json.dumps({"type": "periodic_start",
                                     "payload": {"msg": msg, "period": period}}))

    threads_before = threading.active_count()
    try:
        for period in (0, 0.0001, -1, "fast", float("nan")):  # under 0.05 s or no number
            start(0x100, period)
        assert len(_errors(client, 5)) == 5
        for can_id in (0x101, 0x102, 0x103, 0x104):
            start(can_id, 0.05)
        (error,) = _errors(client, 1)
        assert "at most 3 periodic tasks" in error
        assert hub.stats.periodic_refused == 6
        assert threading.active_count() - threads_before <= 2 + 3  # session threads + tasks
        seen: set[int] = set()
        deadline = time.monotonic() + 5
        while seen != {0x101, 0x102, 0x103}:
            assert time.monotonic() < deadline, f"periodic frames seen: {seen}"
            msg = receiver.recv(1)
            if msg is not None:
                seen.add(msg.arbitration_id)
        client.send_text(json.dumps({"type": "periodic_stop", "payload": 0x101}))
        start(0x105, 0.05)  # a freed slot can be used again
        assert client.recv_message(0.3) is None  # no error this time
    finally:
        client.close()
    deadline = time.monotonic() + 5
    while threading.active_count() > threads_before:  # the client's tasks end with it
        assert time.monotonic() < deadline, "periodic task threads outlived their client"
        time.sleep(0.02)


def test_clients_are_bounded(small_hub: Hub, open_client: OpenClient) -> None:
    hub = small_hub
    clients = [open_client(hub.url) for _ in range(4)]
    with pytest.raises(can.CanInitializationError, match="CAN hub full"):
        open_bus(hub.url)
    assert hub.stats.refused_connections == 1
    clients[0].shutdown()
    deadline = time.monotonic() + 5
    while hub.client_count != 3:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    late = open_client(hub.url)
    late.send(frame(0x77))
    assert recv_exactly(clients[1], 1)[0].arbitration_id == 0x77


@pytest.mark.parametrize(
    "bad",
    [
        {"max_message": 100},
        {"queue_size": 0},
        {"max_periodic": True},
        {"min_period": 0},
        {"min_period": float("inf")},
        {"max_clients": -1},
    ],
)
def test_limits_are_checked(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        HubLimits(**bad)  # type: ignore[arg-type]


def test_bad_bus_requests_are_refused(hub: Hub) -> None:
    for request in (
        {"type": "bus_request", "payload": "x"},
        {"type": "bus_request", "payload": {"config": {"receive_own_messages": "yes"}}},
        {"type": "bus_request", "payload": {"config": {"can_filters": [{"can_id": True}]}}},
        {"type": "message", "payload": {}},
    ):
        client = RawClient(hub.port, bus_request=False)
        try:
            client.send_text(json.dumps(request))
            assert client.wait_closed() == 1002
        finally:
            client.close()
    deadline = time.monotonic() + 5
    while hub.client_count:
        assert time.monotonic() < deadline, "refused sessions did not end"
        time.sleep(0.02)


def test_close_code_from_client_is_read_safely(hub: Hub) -> None:
    client = RawClient(hub.port)
    try:
        client.send_raw(ws_frame(CLOSE, struct.pack(">H", 4999) + b"bye"))
        assert client.wait_closed() == 1000  # answered with a normal closure
    finally:
        client.close()
