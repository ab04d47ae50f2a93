"""svahub as a real process: prints its URL, relays frames, exits 0 on SIGTERM/SIGINT."""

from __future__ import annotations

import signal
from collections.abc import Callable

import can
import pytest

from cli.toolproc import HubProcess
from sva.bus import open_bus
from sva.cli import svahub

TIMEOUT = 15.0


@pytest.fixture
def hub_process(svahub_process: Callable[..., HubProcess]) -> HubProcess:
    return svahub_process("--port", "0", "--channel", "cli-test")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_svahub_relays_and_stops_cleanly(hub_process: HubProcess, sig: signal.Signals) -> None:
    url = hub_process.url()
    assert url.startswith("ws://127.0.0.1:") and url.endswith("/")
    a = open_bus(url)
    b = open_bus(url)
    try:
        assert "cli-test" in a.channel_info
        a.send(can.Message(arbitration_id=0x181, data=[1, 2], is_extended_id=False))
        got = b.recv(TIMEOUT)
        assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x181, b"\x01\x02")
        b.send(can.Message(arbitration_id=0x201, data=[3], is_extended_id=False))
        got = a.recv(TIMEOUT)
        assert got is not None and got.arbitration_id == 0x201
    finally:
        a.shutdown()
        b.shutdown()
    assert hub_process.stop(sig) == 0
    assert hub_process.lines.get(timeout=TIMEOUT) is None  # nothing more on stdout


def test_svahub_stops_with_clients_connected(hub_process: HubProcess) -> None:
    client = open_bus(hub_process.url())
    try:
        assert hub_process.stop(signal.SIGTERM) == 0
        with pytest.raises(can.CanOperationError):
            client.recv(TIMEOUT)
    finally:
        client.shutdown()


def test_svahub_port_in_use_fails(svahub_process: Callable[..., HubProcess]) -> None:
    port = svahub_process("--port", "0").url().rsplit(":", 1)[1].strip("/")
    second = svahub_process("--port", port)
    assert second.proc.wait(TIMEOUT) == 1
    assert "cannot listen" in second.errors()


def test_svahub_refuses_non_loopback_host(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        svahub.main(["--host", "0.0.0.0", "--port", "0"])
    assert info.value.code == 2
    assert "loopback" in capsys.readouterr().err
