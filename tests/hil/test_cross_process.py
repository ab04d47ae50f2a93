"""Hub, node and master as separate processes on the loopback CAN hub.

``svahub --port 0`` (its first stdout line is the URL), ``svanode --bus URL --speed 20
--test-mode``, then a master process: the project's ``svamaster`` CLI (``open``, ``status
--json``, ``close``) and, independent of it, a plain canopen client script
(``canopen_client.py``). Every process ends with SIGTERM and exit status 0; every wait is
bounded; whatever is still running at the end is killed.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

import sva
from cli.toolproc import HubProcess

from .conftest import scaled

SRC_DIR = str(Path(sva.__file__).resolve().parents[1])
CLIENT = str(Path(__file__).with_name("canopen_client.py"))
START_TIMEOUT = scaled(30.0)  # an interpreter start with numpy, canopen, ...
RUN_TIMEOUT = scaled(60.0)
STOP_TIMEOUT = scaled(15.0)


def _env() -> dict[str, str]:
    path = os.pathsep.join(p for p in (SRC_DIR, os.environ.get("PYTHONPATH")) if p)
    # svanode's default parameter file lives in $SVA_STATE_DIR: never the developer's own
    # (~/.local/state/sva), which could hold saved parameters. Created only by a save.
    state = Path(tempfile.gettempdir()) / f"sva-test-state-{os.getpid()}"
    return dict(os.environ, PYTHONPATH=path, PYTHONUNBUFFERED="1", SVA_STATE_DIR=str(state))


class Process:
    """A child process with its stdout lines in a queue (stderr kept for messages)."""

    def __init__(self, name: str, args: list[str]) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._threads = [
            threading.Thread(target=self._read_stdout, daemon=True),
            threading.Thread(target=self._read_stderr, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.stdout.append(line.rstrip("\n"))
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line.rstrip("\n"))

    def describe(self) -> str:
        tail = "\n".join(self.stderr[-15:])
        return f"{self.name} (rc={self.proc.poll()}): stdout {self.stdout[-5:]}\n{tail}"

    def next_line(self, timeout: float = START_TIMEOUT) -> str:
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            pytest.fail(f"{self.name} printed nothing within {timeout:.0f} s: {self.describe()}")
        if line is None:
            self.proc.wait(STOP_TIMEOUT)
            pytest.fail(f"{self.name} ended early: {self.describe()}")
        return line

    def finish(self, timeout: float = RUN_TIMEOUT) -> int:
        """Wait for the process to end by itself; its exit status."""
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} still running after {timeout:.0f} s: {self.describe()}")
        for t in self._threads:
            t.join(STOP_TIMEOUT)
        return rc

    def terminate(self) -> int:
        """SIGTERM, then its exit status."""
        assert self.proc.poll() is None, f"{self.name} ended before SIGTERM: {self.describe()}"
        self.proc.send_signal(signal.SIGTERM)
        return self.finish(STOP_TIMEOUT)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(STOP_TIMEOUT)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()


@dataclass
class Line:
    """A running hub with one node on it."""

    url: str
    hub: HubProcess
    node: Process
    processes: list[Process]

    def run(self, name: str, *args: str) -> tuple[int, Process]:
        proc = Process(name, list(args))
        self.processes.append(proc)
        return proc.finish(), proc

    def stop_all(self) -> None:
        """SIGTERM to the node, then the hub: both exit 0."""
        assert self.node.terminate() == 0, self.node.describe()
        assert any(line.startswith("svanode: stopped after") for line in self.node.stdout), (
            self.node.describe()
        )
        assert self.hub.stop(timeout=STOP_TIMEOUT) == 0, self.hub.describe()


@pytest.fixture
def line(svahub_process: Callable[..., HubProcess]) -> Iterator[Line]:
    processes: list[Process] = []
    try:
        hub = svahub_process("--port", "0")  # (the fixture ends it, after the node)
        url = hub.url(START_TIMEOUT)
        assert url.startswith("ws://127.0.0.1:") and url.endswith("/"), url
        node = Process(
            "svanode",
            ["-m", "sva.cli.svanode", "--bus", url, "--node-id", "0x20", "--speed", "20",
             "--test-mode"],
        )
        processes.append(node)
        banner = node.next_line()
        assert banner.startswith("svanode: node 0x20 on"), banner
        yield Line(url, hub, node, processes)
    finally:
        for proc in reversed(processes):
            proc.kill()


def test_svamaster_opens_through_the_hub(line: Line) -> None:
    pytest.importorskip("sva.cli.svamaster", reason="svamaster not available")
    master = ["-m", "sva.cli.svamaster", "--bus", line.url, "--sdo-timeout", "5"]
    rc, proc = line.run("svamaster open", *master, "open", "--timeout", str(RUN_TIMEOUT))
    assert rc == 0, proc.describe()
    assert proc.stdout and proc.stdout[-1].startswith("open: S5_OPEN after"), proc.describe()

    rc, proc = line.run("svamaster status", *master, "status", "--json")
    assert rc == 0, proc.describe()
    status = json.loads("\n".join(proc.stdout))
    assert status["state"] == "S5_OPEN" and status["state_code"] == 5
    assert status["nmt_state"] == "OPERATIONAL"
    assert abs(status["position"]["value"] - 90.0) < 1.0
    assert status["position"]["source"] == "sensor"

    rc, proc = line.run("svamaster close", *master, "close", "--timeout", str(RUN_TIMEOUT))
    assert rc == 0, proc.describe()
    assert proc.stdout[-1].startswith("close: S4_CLOSED after"), proc.describe()
    line.stop_all()


def test_plain_canopen_client_opens_through_the_hub(line: Line) -> None:
    results = []
    for word in ("open", "close"):
        rc, proc = line.run(
            f"client {word}", CLIENT, "--bus", line.url, "--timeout", str(RUN_TIMEOUT), word
        )
        assert rc == 0, proc.describe()
        results.append(json.loads(proc.stdout[-1]))
    opened, closed = results
    assert opened["ok"] and opened["states"][-2:] == [10, 5] and opened["state"] == 5
    assert abs(opened["position"] - 90.0) < 1.0
    assert closed["ok"] and closed["states"][-2:] == [9, 4] and closed["state"] == 4
    assert abs(closed["position"]) < 1.0
    line.stop_all()
