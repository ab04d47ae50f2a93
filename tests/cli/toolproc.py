"""The tools as child processes: their environment, a bounded run, one ``svanode`` on an
in-process loopback hub for a test module (shared by test_cli_ux and test_cli_raw), and
``svahub`` as a child (:class:`HubProcess`; the ``svahub_process`` fixture of
tests/conftest.py)."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import pytest

import sva
from sva.bus import Hub

SRC_DIR = str(Path(sva.__file__).resolve().parents[1])
TIMEOUT = 60.0  # an interpreter start with numpy and canopen on a loaded 2-core machine


def tool_env(home: Path, **extra: str) -> dict[str, str]:
    """The environment of a child: this source tree, no bus named by the machine (no SVA_BUS,
    no CAN_* variables, a HOME without python-can config files) and its own state dir."""
    env = {k: v for k, v in os.environ.items()
           if k != "SVA_BUS" and not k.startswith("CAN_")}
    path = os.pathsep.join(p for p in (SRC_DIR, os.environ.get("PYTHONPATH")) if p)
    env.update(PYTHONPATH=path, HOME=str(home), SVA_STATE_DIR=str(home / "state"),
               PYTHONUNBUFFERED="1")
    env.update(extra)
    return env


def run_tool(tool: str, *args: str, env: dict[str, str], timeout: float = TIMEOUT,
             cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", f"sva.cli.{tool}", *args], env=env,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def wait_for_text(log: Path, text: str, proc: subprocess.Popen[Any] | None,
                  timeout: float = TIMEOUT) -> bool:
    """Poll the node's log for ``text`` until it appears or the process ends (bounded);
    ``proc`` None: a process someone else watches (a fixture's)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text():
            return True
        if proc is None:
            time.sleep(0.1)  # a bounded poll interval, not a synchronisation
            continue
        if proc.poll() is not None:
            return False
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(0.1)  # a bounded poll interval, not a synchronisation
    return False


@contextlib.contextmanager
def svanode_on_hub(name: str, *node_args: str, bus_by_env: bool = False
                   ) -> Iterator[tuple[str, Path, Path]]:
    """A hub on 127.0.0.1 (ephemeral port) and one ``svanode --node-id 0x20 NODE_ARGS`` on it,
    named its bus by ``--bus`` or, with ``bus_by_env``, by $SVA_BUS alone. Yields (hub URL,
    home directory, node log); the node is stopped (killed if it must) at the end."""
    with tempfile.TemporaryDirectory(prefix=f"sva-{name}-") as tmp, \
            Hub(port=0, channel=name) as hub:
        home = Path(tmp)
        log = home / "node.log"
        env = tool_env(home, SVA_BUS=hub.url) if bus_by_env else tool_env(home)
        bus = () if bus_by_env else ("--bus", hub.url)
        with log.open("w") as out:
            node = subprocess.Popen(
                [sys.executable, "-m", "sva.cli.svanode", "--node-id", "0x20", *bus,
                 *node_args],
                env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
        try:
            if not wait_for_text(log, "svanode: node 0x20 on ", node):
                pytest.fail(f"svanode did not start: {log.read_text()}")
            yield hub.url, home, log
        finally:
            node.terminate()
            try:
                node.wait(TIMEOUT)
            except subprocess.TimeoutExpired:
                node.kill()
                node.wait()


class HubProcess:
    """``python -m sva.cli.svahub ARGS`` as a child: its stdout lines (the URL first) and its
    stderr lines (the log) each in a queue, read by a thread of their own; every wait on it
    is bounded. End it with :meth:`stop` or :meth:`close` (the fixture closes it anyway)."""

    def __init__(self, *args: str, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sva.cli.svahub", *args], env=env,
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        #: stdout, line by line; None once it ended.
        self.lines: queue.Queue[str | None] = queue.Queue()
        #: stderr, line by line; None once it ended (all of it also in ``stderr``).
        self.log: queue.Queue[str | None] = queue.Queue()
        self.stderr: list[str] = []
        self._readers = [
            threading.Thread(target=self._read, args=(self.proc.stdout, self.lines, []),
                             daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stderr, self.log, self.stderr),
                             daemon=True)]
        for reader in self._readers:
            reader.start()

    @staticmethod
    def _read(stream: IO[str] | None, lines: queue.Queue[str | None], kept: list[str]
              ) -> None:
        assert stream is not None
        for line in stream:
            kept.append(line.rstrip("\n"))
            lines.put(line.rstrip("\n"))
        lines.put(None)

    def describe(self) -> str:
        """Its exit status (None: running) and the end of its log, for a failure message."""
        tail = "\n".join(self.stderr[-15:])
        return f"svahub (rc={self.proc.poll()}):\n{tail}"

    def url(self, timeout: float = TIMEOUT) -> str:
        """Its first stdout line, the hub's URL (the test fails if none comes)."""
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            pytest.fail(f"svahub printed nothing within {timeout:g} s: {self.describe()}")
        if line is None:
            self.proc.wait(timeout)
            self._readers[1].join(timeout)  # all of its stderr, for the message
            pytest.fail(f"svahub ended early: {self.describe()}")
        return line

    def wait_log(self, *texts: str, timeout: float = TIMEOUT) -> str:
        """The next log line that contains every one of ``texts`` (the test fails if none
        comes within ``timeout``, or the log ends)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.log.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"no svahub log line with {texts} within {timeout:g} s: "
                            f"{self.describe()}")
            if line is None:
                pytest.fail(f"svahub's log ended without a line with {texts}: "
                            f"{self.describe()}")
            if all(text in line for text in texts):
                return line

    def stop(self, sig: signal.Signals = signal.SIGTERM, timeout: float = TIMEOUT) -> int:
        """Send ``sig`` and return its exit status (the test fails if it does not end)."""
        assert self.proc.poll() is None, f"svahub ended before {sig.name}: {self.describe()}"
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"svahub still running {timeout:g} s after {sig.name}")

    def errors(self, timeout: float = TIMEOUT) -> str:
        """Everything it wrote to stderr, once it ended (killed if it still runs)."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout)
        self._readers[1].join(timeout)
        return "\n".join(self.stderr)

    def close(self, timeout: float = TIMEOUT) -> None:
        """Kill it if it still runs, and close its pipes."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout)
        for reader in self._readers:
            reader.join(timeout)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
