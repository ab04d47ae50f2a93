"""svahub as a real process: prints its URL, relays frames, exits 0 on SIGTERM/SIGINT."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

import sva
from sva.bus import open_bus
from sva.cli import svahub

SRC_DIR = str(Path(sva.__file__).resolve().parents[1])
TIMEOUT = 15.0


class HubProcess:
    """``python -m sva.cli.svahub`` with its stdout lines in a queue."""

    def __init__(self, *args: str) -> None:
        path = os.pathsep.join(p for p in (SRC_DIR, os.environ.get("PYTHONPATH")) if p)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sva.cli.svahub", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONPATH=path),
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def first_line(self) -> str:
        try:
            line = self.lines.get(timeout=TIMEOUT)
        except queue.Empty:
            pytest.fail(f"svahub printed nothing within {TIMEOUT} s")
        assert line is not None, f"svahub ended early: {self.stop_output()}"
        return line

    def stop_output(self) -> str:
        """End the process (if still running) and return what it wrote to stderr."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(TIMEOUT)
        assert self.proc.stderr is not None
        return self.proc.stderr.read()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(TIMEOUT)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()


@pytest.fixture
def hub_process() -> Iterator[HubProcess]:
    proc = HubProcess("--port", "0", "--channel", "cli-test")
    try:
        yield proc
    finally:
        proc.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_svahub_relays_and_stops_cleanly(hub_process: HubProcess, sig: signal.Signals) -> None:
    url = hub_process.first_line()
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
    hub_process.proc.send_signal(sig)
    assert hub_process.proc.wait(TIMEOUT) == 0
    assert hub_process.lines.get(timeout=TIMEOUT) is None  # nothing more on stdout


def test_svahub_stops_with_clients_connected(hub_process: HubProcess) -> None:
    url = hub_process.first_line()
    client = open_bus(url)
    try:
        hub_process.proc.send_signal(signal.SIGTERM)
        assert hub_process.proc.wait(TIMEOUT) == 0
        with pytest.raises(can.CanOperationError):
            client.recv(TIMEOUT)
    finally:
        client.shutdown()


def test_svahub_port_in_use_fails() -> None:
    first = HubProcess("--port", "0")
    try:
        url = first.first_line()
        port = url.rsplit(":", 1)[1].strip("/")
        second = HubProcess("--port", port)
        try:
            assert second.proc.wait(TIMEOUT) == 1
            err = second.stop_output()
            assert "cannot listen" in err
        finally:
            second.close()
    finally:
        first.close()


def test_svahub_refuses_non_loopback_host(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        svahub.main(["--host", "0.0.0.0", "--port", "0"])
    assert info.value.code == 2
    assert "loopback" in capsys.readouterr().err
