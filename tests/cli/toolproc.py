"""The tools as child processes: their environment, a bounded run, and one ``svanode`` on an
in-process loopback hub for a test module (shared by test_cli_ux and test_cli_raw)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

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
