"""The loopback CAN hub: fan-out between clients, ordering, clean stop, robustness."""

from __future__ import annotations

import http.client
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from can.interfaces import virtual

import sva
from sva.bus import Hub, HubError, wait_for_hub

from .conftest import assert_nothing_more, frame, recv_exactly

OpenClient = Callable[..., can.BusABC]
SRC_DIR = str(Path(sva.__file__).resolve().parents[1])


def test_url_and_state(hub: Hub) -> None:
    assert hub.running
    assert hub.url == f"ws://127.0.0.1:{hub.port}/"
    assert hub.port != 0
    assert hub.client_count == 0


def test_two_clients_exchange_both_ways(hub: Hub, open_client: OpenClient) -> None:
    a = open_client(hub.url)
    b = open_client(hub.url)
    assert "sva CAN hub 'test-hub'" in a.channel_info
    a.send(frame(0x181, [1, 2, 3]))
    b.send(frame(0x201, [4]))
    (got_b,) = recv_exactly(b, 1)
    (got_a,) = recv_exactly(a, 1)
    assert (got_b.arbitration_id, bytes(got_b.data)) == (0x181, b"\x01\x02\x03")
    assert (got_a.arbitration_id, bytes(got_a.data)) == (0x201, b"\x04")
    assert_nothing_more(a)
    assert_nothing_more(b)


def test_fan_out_once_to_every_other_client(hub: Hub, open_client: OpenClient) -> None:
    a, b, c = (open_client(hub.url) for _ in range(3))
    assert hub.client_count == 3
    a.send(frame(0x701, [0x05]))
    for bus in (b, c):
        (got,) = recv_exactly(bus, 1)
        assert got.arbitration_id == 0x701
    for bus in (a, b, c):
        assert_nothing_more(bus)


def test_receive_own_messages(hub: Hub, open_client: OpenClient) -> None:
    a = open_client(hub.url, receive_own_messages=True)
    b = open_client(hub.url)
    a.send(frame(0x123, [9]))
    assert recv_exactly(a, 1)[0].arbitration_id == 0x123
    assert recv_exactly(b, 1)[0].arbitration_id == 0x123
    assert_nothing_more(a)
    assert_nothing_more(b)


def test_frame_fields_survive(hub: Hub, open_client: OpenClient) -> None:
    a = open_client(hub.url)
    b = open_client(hub.url)
    sent = [
        can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=bytes(range(8))),
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x601, is_extended_id=False, is_remote_frame=True, dlc=8),
    ]
    for msg in sent:
        a.send(msg)
    for want, got in zip(sent, recv_exactly(b, len(sent)), strict=True):
        assert got.equals(want, timestamp_delta=None, check_channel=False, check_direction=False)


def test_burst_both_ways_in_order_without_loss(hub: Hub, open_client: OpenClient) -> None:
    count = 500
    a = open_client(hub.url)
    b = open_client(hub.url)

    def burst(bus: can.BusABC, can_id: int) -> None:
        for i in range(count):
            bus.send(frame(can_id, i.to_bytes(2, "big")))

    sender = threading.Thread(target=burst, args=(b, 0x2B))
    sender.start()
    burst(a, 0x1A)
    sender.join(10)
    assert not sender.is_alive()
    for bus, can_id in ((b, 0x1A), (a, 0x2B)):
        got = recv_exactly(bus, count, timeout=15)
        assert {m.arbitration_id for m in got} == {can_id}
        assert [int.from_bytes(m.data, "big") for m in got] == list(range(count))
        assert_nothing_more(bus)


def test_server_side_filters(hub: Hub, open_client: OpenClient) -> None:
    a = open_client(hub.url, can_filters=[{"can_id": 0x700, "can_mask": 0x780}])
    b = open_client(hub.url)
    for can_id in (0x181, 0x720, 0x201, 0x77F):
        b.send(frame(can_id))
    assert [m.arbitration_id for m in recv_exactly(a, 2)] == [0x720, 0x77F]
    assert_nothing_more(a)


def test_periodic_task_can_be_modified(hub: Hub, open_client: OpenClient) -> None:
    # canopen updates PDO/heartbeat tasks with modify_data(); python-can-remote's own task
    # raises TypeError there, HubClientBus uses python-can's thread-based task.
    a = open_client(hub.url)
    b = open_client(hub.url)
    task = a.send_periodic(frame(0x720, [0x05]), 0.01)
    try:
        assert recv_exactly(b, 1)[0].data == b"\x05"
        assert isinstance(task, can.ModifiableCyclicTaskABC)
        task.modify_data(frame(0x720, [0x7F]))
        deadline = time.monotonic() + 5
        while (msg := b.recv(1)) is not None and msg.data != b"\x7f":
            assert time.monotonic() < deadline
        assert msg is not None
    finally:
        task.stop()


def test_stock_python_can_remote_client(hub: Hub, open_client: OpenClient) -> None:
    ours = open_client(hub.url)
    stock = can.Bus(interface="remote", channel=hub.url, ignore_config=True)
    try:
        assert type(stock).__name__ == "RemoteBus"
        stock.send(frame(0x181, [1]))
        assert recv_exactly(ours, 1)[0].arbitration_id == 0x181
        ours.send(frame(0x201, [2]))
        assert recv_exactly(stock, 1)[0].arbitration_id == 0x201
    finally:
        stock.shutdown()


def test_local_bus_in_the_hub_process(hub: Hub, open_client: OpenClient) -> None:
    client = open_client(hub.url)
    with hub.open_local_bus() as local:
        client.send(frame(0x100))
        assert recv_exactly(local, 1)[0].arbitration_id == 0x100
        local.send(frame(0x101))
        assert recv_exactly(client, 1)[0].arbitration_id == 0x101


def test_two_hubs_are_separate_buses(open_client: OpenClient) -> None:
    with (
        Hub(channel="same", close_timeout=0.2) as one,
        Hub(channel="same", close_timeout=0.2) as two,
    ):
        a1, b1 = open_client(one.url), open_client(one.url)
        b2 = open_client(two.url)
        a1.send(frame(0x42))
        assert recv_exactly(b1, 1)[0].arbitration_id == 0x42
        assert_nothing_more(b2)


def test_stop_closes_clients_and_frees_the_port(open_client: OpenClient) -> None:
    hub = Hub(close_timeout=0.5)
    url = hub.start()
    port = hub.port
    idle = open_client(url)  # never reads: the hub has to cut it after close_timeout
    reader = open_client(url)
    errors: list[Exception] = []

    def read_until_closed() -> None:
        try:
            while reader.recv(5) is not None:
                pass
        except can.CanOperationError as exc:
            errors.append(exc)

    thread = threading.Thread(target=read_until_closed)
    thread.start()
    started = time.monotonic()
    hub.stop()
    assert time.monotonic() - started < 3.0
    thread.join(5)
    assert not thread.is_alive()
    assert errors and "CAN hub" in str(errors[0])
    assert not hub.running
    assert hub.client_count == 0
    with pytest.raises(can.CanOperationError):
        idle.recv(2)
    with pytest.raises(can.CanOperationError):
        idle.send(frame(1))
    idle.shutdown()  # must not raise although the hub is gone
    with pytest.raises(can.CanInitializationError):
        open_client(url)
    with Hub(port=port) as again:  # the port is free again
        assert again.port == port
    hub.stop()  # idempotent


def test_hub_can_restart(open_client: OpenClient) -> None:
    hub = Hub(close_timeout=0.2)
    try:
        for _ in range(2):
            url = hub.start()
            a, b = open_client(url), open_client(url)
            a.send(frame(0x10))
            assert recv_exactly(b, 1)[0].arbitration_id == 0x10
            hub.stop()
    finally:
        hub.stop()


def test_killed_client_is_cleaned_up(hub: Hub, open_client: OpenClient) -> None:
    code = (
        "import sys, time\n"
        "from sva.bus import open_bus\n"
        f"bus = open_bus({hub.url!r})\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([SRC_DIR, os.environ.get("PYTHONPATH", "")]))
    child = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        a = open_client(hub.url)
        b = open_client(hub.url)
        assert hub.client_count == 3
        for i in range(5000):  # the child never reads: fill its socket
            a.send(frame(0x300, i.to_bytes(2, "big")))
        child.send_signal(signal.SIGKILL)
        child.wait(10)
        for i in range(50):
            a.send(frame(0x301, [i]))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
        if child.stdout is not None:
            child.stdout.close()
    deadline = time.monotonic() + 10
    while hub.client_count != 2:
        assert time.monotonic() < deadline, "the killed client's session did not end"
        time.sleep(0.02)
    # Its virtual bus is gone from the hub's channel (no queue growing forever).
    assert len(virtual.channels[hub._virtual_channel]) == 2
    got = recv_exactly(b, 5050, timeout=20)
    assert [m.arbitration_id for m in got[-50:]] == [0x301] * 50
    a.send(frame(0x302))
    assert recv_exactly(b, 1)[0].arbitration_id == 0x302


def test_health_and_status_page(hub: Hub) -> None:
    wait_for_hub(hub.url, timeout=2)

    def get(path: str) -> tuple[int, bytes]:
        conn = http.client.HTTPConnection("127.0.0.1", hub.port, timeout=5)
        try:
            conn.request("GET", path)
            response = conn.getresponse()
            return response.status, response.read()
        finally:
            conn.close()

    status, body = get("/health")
    assert status == 200 and b"test-hub" in body
    status, body = get("/")
    assert status == 200 and b"<html" in body.lower()
    # python-can-remote 0.3.0 serves any readable file here; the hub must not.
    assert get("/../../../../../../../../etc/hostname")[0] == 404
    assert get("/assets/../../server.py")[0] == 404


def test_wait_for_hub_times_out() -> None:
    with Hub() as hub:
        url = hub.url
    started = time.monotonic()
    with pytest.raises(TimeoutError, match="no CAN hub answering"):
        wait_for_hub(url, timeout=0.3)
    assert time.monotonic() - started < 2


def test_bad_arguments_and_states() -> None:
    with pytest.raises(ValueError, match="loopback"):
        Hub(host="0.0.0.0")
    with pytest.raises(ValueError, match="loopback"):
        Hub(host="192.168.1.1")
    with pytest.raises(ValueError, match="port"):
        Hub(port=70000)
    hub = Hub()
    with pytest.raises(HubError, match="not running"):
        _ = hub.url
    with hub:
        with pytest.raises(HubError, match="running already"):
            hub.start()
        with pytest.raises(HubError, match="cannot listen"):
            Hub(port=hub.port).start()


def test_ipv6_loopback(open_client: OpenClient) -> None:
    try:
        hub = Hub(host="::1", close_timeout=0.2)
        hub.start()
    except HubError as exc:
        pytest.skip(f"no IPv6 loopback here: {exc}")
    try:
        assert hub.url.startswith("ws://[::1]:")
        a, b = open_client(hub.url), open_client(hub.url)
        a.send(frame(0x55))
        assert recv_exactly(b, 1)[0].arbitration_id == 0x55
    finally:
        hub.stop()


def test_notifier_on_a_hub_client(hub: Hub, open_client: OpenClient) -> None:
    # The way canopen reads a bus: a python-can Notifier thread calling recv().
    a = open_client(hub.url)
    b = open_client(hub.url)
    reader = can.BufferedReader()
    notifier = can.Notifier(b, [reader], timeout=0.1)
    try:
        a.send(frame(0x581, [0x60]))
        got = reader.get_message(5)
        assert got is not None and got.arbitration_id == 0x581
    finally:
        notifier.stop(5)
    assert reader.get_message(0.1) is None


def test_shutdown_while_another_thread_reads(hub: Hub, open_client: OpenClient) -> None:
    bus = open_client(hub.url)
    outcome: list[object] = []

    def read() -> None:
        try:
            outcome.append(bus.recv(5))
        except can.CanOperationError as exc:
            outcome.append(exc)

    thread = threading.Thread(target=read)
    thread.start()
    started = time.monotonic()
    bus.shutdown()
    thread.join(10)
    assert not thread.is_alive()
    assert time.monotonic() - started < 5
    assert len(outcome) == 1
