"""When the hub goes away (issue 7, item 11): a reconnecting hub bus waits quietly, logs once
per change of state, reconnects to a restarted hub, and gives up only when told to; svanode
built on it stays reachable across a hub restart and exits non-zero only on giving up."""

from __future__ import annotations

import logging
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

import sva
from sva.bus import Hub, ReconnectingHubBus, open_bus

from .conftest import frame, recv_exactly

SRC_DIR = str(Path(sva.__file__).resolve().parents[1])
REMOTE_LOGGER = "sva.bus.remote"


@pytest.fixture(autouse=True)
def quick_backoff(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ReconnectingHubBus, "BACKOFF_START", 0.02)
    monkeypatch.setattr(ReconnectingHubBus, "BACKOFF_MAX", 0.1)


@pytest.fixture
def restartable_hub() -> Iterator[Hub]:
    hub = Hub(close_timeout=0.2)
    hub.start()
    try:
        yield hub
    finally:
        hub.stop()


def _until(condition: object, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _records(caplog: pytest.LogCaptureFixture, level: int) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.name == REMOTE_LOGGER and r.levelno >= level]


def test_reconnects_to_a_restarted_hub(
    restartable_hub: Hub, caplog: pytest.LogCaptureFixture
) -> None:
    hub = restartable_hub
    caplog.set_level(logging.DEBUG, REMOTE_LOGGER)
    port = hub.port
    bus = open_bus(hub.url, reconnect=True)
    other = open_bus(hub.url)
    try:
        assert isinstance(bus, ReconnectingHubBus) and bus.connected
        other.send(frame(0x10))
        assert recv_exactly(bus, 1)[0].arbitration_id == 0x10
        hub.stop()
        other.shutdown()
        # recv neither raises nor spins: it notices the loss and waits quietly.
        for _ in range(10):
            assert bus.recv(0.05) is None
        assert not bus.connected
        bus.send(frame(0x11))  # dropped and counted, no exception
        bus.send(frame(0x12))
        assert bus.frames_dropped == 2
        assert len(_records(caplog, logging.WARNING)) == 1
        assert "lost the connection" in _records(caplog, logging.WARNING)[0]

        hub2 = Hub(port=port, close_timeout=0.2)
        hub2.start()
        try:
            _until(lambda: bus.connected, "the reconnection")
            other = open_bus(hub2.url)
            bus.send(frame(0x13))
            assert recv_exactly(other, 1)[0].arbitration_id == 0x13
            other.send(frame(0x14))
            assert recv_exactly(bus, 1)[0].arbitration_id == 0x14
            assert bus.reconnects == 1
        finally:
            other.shutdown()
            hub2.stop()
        warnings = _records(caplog, logging.WARNING)
        assert len(warnings) == 2 and "reconnected" in warnings[1], warnings
        assert not _records(caplog, logging.ERROR)
    finally:
        bus.shutdown()


def test_gives_up_after_the_timeout(
    restartable_hub: Hub, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, REMOTE_LOGGER)
    bus = open_bus(restartable_hub.url, reconnect=True, reconnect_timeout=1.0)
    try:
        restartable_hub.stop()
        assert isinstance(bus, ReconnectingHubBus)
        assert bus.recv(0.05) is None  # notices the loss
        assert bus.gave_up.wait(10)
        with pytest.raises(can.CanOperationError, match="gave up"):
            bus.recv(0.1)
        with pytest.raises(can.CanOperationError, match="gave up"):
            bus.send(frame(0x1))
        errors = _records(caplog, logging.ERROR)
        assert len(errors) == 1 and "gave up reconnecting" in errors[0]
    finally:
        bus.shutdown()
    bus.shutdown()  # twice is fine


def test_shutdown_while_reconnecting_is_prompt(restartable_hub: Hub) -> None:
    bus = open_bus(restartable_hub.url, reconnect=True)
    restartable_hub.stop()
    assert bus.recv(0.3) is None
    started = time.monotonic()
    bus.shutdown()
    assert time.monotonic() - started < 3.0
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.recv(0.1)


def test_reconnect_options_on_other_buses_are_ignored() -> None:
    bus = open_bus("virtual:reconnect-test", reconnect=True, reconnect_timeout=1.0)
    try:
        assert not isinstance(bus, ReconnectingHubBus)
    finally:
        bus.shutdown()
    with pytest.raises(ValueError, match="reconnect_timeout"):
        ReconnectingHubBus("ws://127.0.0.1:1/", reconnect_timeout=-1)


# -- svanode ---------------------------------------------------------------------------------


class _Child:
    def __init__(self, args: list[str]) -> None:
        path = os.pathsep.join(p for p in (SRC_DIR, os.environ.get("PYTHONPATH")) if p)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sva.cli.svanode", *args],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True, env=dict(os.environ, PYTHONPATH=path, PYTHONUNBUFFERED="1"),
        )
        self.stderr: queue.Queue[str | None] = queue.Queue()
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.put(line.rstrip("\n"))
        self.stderr.put(None)

    def wait_for_line(self, text: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.stderr.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                line = ""
            if line is None:
                pytest.fail(f"svanode ended before {text!r}: {self.lines[-10:]}")
            self.lines.append(line)
            if text in line:
                return
            assert time.monotonic() < deadline, f"no {text!r} from svanode: {self.lines[-10:]}"

    def rest(self) -> list[str]:
        while (line := self.stderr.get(timeout=10)) is not None:
            self.lines.append(line)
        return self.lines

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        if self.proc.stderr is not None:
            self.proc.stderr.close()


def _sdo_read_device_type(hub_url: str, node_id: int) -> bytes:
    """An SDO upload of 0x1000 through the hub; the server's answer frame's data."""
    with open_bus(hub_url) as master:
        master.send(frame(0x600 + node_id, [0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            msg = master.recv(1)
            if msg is not None and msg.arbitration_id == 0x580 + node_id:
                return bytes(msg.data)
    raise AssertionError("no SDO answer from svanode")


def test_svanode_outlives_a_hub_restart_and_gives_up_when_told() -> None:
    hub = Hub(close_timeout=0.2)
    url = hub.start()
    port = hub.port
    node = _Child(["--bus", url, "--node-id", "0x21", "--reconnect-timeout", "2"])
    try:
        with open_bus(url) as listener:
            boot = listener.recv(30)  # the boot-up message, once svanode is up
            assert boot is not None and boot.arbitration_id == 0x721
        assert _sdo_read_device_type(url, 0x21)[0] == 0x43
        hub.stop()
        node.wait_for_line("lost the connection")
        hub = Hub(port=port, close_timeout=0.2)
        hub.start()
        node.wait_for_line("reconnected to CAN hub")
        assert node.proc.poll() is None
        assert _sdo_read_device_type(url, 0x21)[0] == 0x43  # reachable again
        hub.stop()
        assert node.proc.wait(30) == 1
        lines = node.rest()
    finally:
        hub.stop()
        node.close()
    loud = [line for line in lines if " ERROR " in line or " WARNING " in line]
    assert any("gave up reconnecting" in line for line in loud), lines[-10:]
    # Once per change of state (lost, reconnected, lost, gave up), plus what the node's
    # Notifier logs in the moment between giving up and svanode's stop: a handful, not ~90/s.
    assert len(loud) <= 12, loud
    assert any("svanode: error: lost the CAN hub" in line for line in lines)
