"""Issue 8, the first "Why": ``svamaster close --timeout 30`` printed canopen's "Transfer
aborted by client" twice and an SDO error that never named the bus, the same with no node
running, a wrong node-ID (tests/cli/test_cli_ux.py) or a node in STOPPED. Here the two other
cases, from real processes: the error names the node and the bus and says what to check."""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from cli.toolproc import run_tool, svanode_on_hub, tool_env
from sva.bus import Hub
from sva.cli import svamaster

HINT = "is svanode running? right --node-id? node STOPPED?"


def _master(url: str, home: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return run_tool("svamaster", "--bus", url, "--sdo-timeout", "0.3", *args,
                    env=tool_env(home))


def _assert_named(proc: subprocess.CompletedProcess[str], url: str) -> None:
    assert proc.returncode == svamaster.EXIT_ERROR, proc.stderr
    assert f"no answer from node 0x20 on {url}" in proc.stderr and HINT in proc.stderr
    assert "Transfer aborted" not in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_no_node_on_the_hub() -> None:
    with tempfile.TemporaryDirectory(prefix="sva-no-node-") as tmp, \
            Hub(port=0, channel="no-node") as hub:
        _assert_named(_master(hub.url, Path(tmp), "close", "--timeout", "30"), hub.url)


@pytest.fixture
def stopped_node() -> Iterator[tuple[str, Path]]:
    with svanode_on_hub("stopped") as (url, home, _):
        stop = _master(url, home, "nmt", "stop")
        assert stop.returncode == svamaster.EXIT_OK, stop.stderr
        yield url, home


def test_a_stopped_node(stopped_node: tuple[str, Path]) -> None:
    url, home = stopped_node
    # --no-start: as the README's "close" on a node someone stopped (without it, svamaster
    # starts the node first and the command goes through)
    _assert_named(_master(url, home, "close", "--timeout", "30", "--no-start"), url)
    assert _master(url, home, "status").returncode == svamaster.EXIT_OK  # started again
