"""The tools as a person meets them, from real processes: which bus (--bus anywhere, $SVA_BUS,
python-can's ~/.canrc), errors that say what to do, --version, and a reader that closes stdout
(``svamaster status | head -1``) ending the tool with status 0 and no traceback.

One loopback hub (in this process, 127.0.0.1, ephemeral port) and one ``svanode`` process
(named its bus by $SVA_BUS) serve the module; every child process is bounded by a timeout
and whatever still runs at the end is killed.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

import sva
from cli.toolproc import TIMEOUT, run_tool, svanode_on_hub, tool_env
from sva.cli import svamaster

TOOLS = ("svamaster", "svanode", "svasim", "svahub")


def run_stdout_closed(tool: str, *args: str, env: dict[str, str]) -> tuple[int, str]:
    """Run with a stdout pipe whose reading end is closed at once, as ``| head`` does when
    it has read enough: every write of the tool fails with EPIPE. Exit status and stderr."""
    proc = subprocess.Popen([sys.executable, "-m", f"sva.cli.{tool}", *args], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    proc.stdout.close()
    try:
        _, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"{tool} {' '.join(args)} did not end after its stdout was closed")
    return proc.returncode, err


def assert_clean(err: str) -> None:
    assert "Traceback" not in err, err
    assert "Broken pipe" not in err and "BrokenPipe" not in err, err


@pytest.fixture
def home(tmp_path: Path) -> Path:
    return tmp_path


# -- no node needed -----------------------------------------------------------------------
@pytest.mark.parametrize("tool", TOOLS)
def test_version(tool: str, home: Path) -> None:
    proc = run_tool(tool, "--version", env=tool_env(home))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"{tool} {sva.__version__} (python-can ")


def test_svasim_list_into_a_closed_pipe(home: Path) -> None:
    rc, err = run_stdout_closed("svasim", "list", env=tool_env(home))
    assert rc == 0
    assert_clean(err)


def test_svasim_list_piped_to_head(home: Path) -> None:
    proc = subprocess.run(
        ["bash", "-c", f"set -o pipefail; {sys.executable} -m sva.cli.svasim list | head -1"],
        env=tool_env(home), capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("paper-1 ") and proc.stdout.count("\n") == 1
    assert_clean(proc.stderr)


def test_svamaster_without_a_bus_names_the_default_and_stops(home: Path) -> None:
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf names a bus on this machine")
    proc = run_tool("svamaster", "--sdo-timeout", "30", "status", env=tool_env(home),
                    cwd=home)
    assert proc.returncode == svamaster.EXIT_USAGE
    # says which bus it would have used, and how to name one; no 30 s SDO wait first
    for words in ("virtual:sva", "no node can answer", "--bus hub", "SVA_BUS", "~/.canrc"):
        assert words in proc.stderr, proc.stderr
    assert proc.stdout == ""


def test_a_bad_sva_bus_is_named(home: Path) -> None:
    proc = run_tool("svamaster", "status", env=tool_env(home, SVA_BUS="ws://10.1.2.3:1/"))
    assert proc.returncode == 2
    assert "$SVA_BUS='ws://10.1.2.3:1/'" in proc.stderr and "loopback" in proc.stderr


def test_svanode_without_socketcan_hints_at_vcan_and_the_hub(home: Path) -> None:
    # no such interface here (and no SocketCAN at all in this machine's kernel): either way
    # the message says what to do
    proc = run_tool("svanode", "--bus", "svanone0", "--params", "none", env=tool_env(home))
    assert proc.returncode == 1, proc.stderr
    assert "scripts/setup-vcan.sh" in proc.stderr and "svahub" in proc.stderr
    assert "--bus hub" in proc.stderr
    assert "Traceback" not in proc.stderr


# -- against a node on a hub ----------------------------------------------------------------
@dataclass
class NodeLine:
    url: str
    log: Path
    home: Path

    def env(self, **extra: str) -> dict[str, str]:
        return tool_env(self.home, **extra)

    def master(self, *args: str, **extra: str) -> subprocess.CompletedProcess[str]:
        return run_tool("svamaster", *args, env=self.env(**extra))


@pytest.fixture(scope="module")
def line() -> Iterator[NodeLine]:
    # the node is named its bus by $SVA_BUS alone
    with svanode_on_hub("cli-ux", "--speed", "20", "--params", "none",
                        bus_by_env=True) as (url, home, log):
        yield NodeLine(url, log, home)


def test_sva_bus_names_the_bus_of_svamaster_and_svanode(line: NodeLine) -> None:
    proc = line.master("status", SVA_BUS=line.url)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("node 0x20  NMT OPERATIONAL")
    # svanode found the hub through $SVA_BUS too (its banner names it)
    banner = next(t for t in line.log.read_text().splitlines() if t.startswith("svanode: node"))
    assert f"on {line.url}," in banner


def test_bus_after_the_sub_command_beats_sva_bus(line: NodeLine) -> None:
    # $SVA_BUS names a hub that is not there: --bus, after the sub-command, wins
    proc = line.master("status", "--json", "--bus", line.url, SVA_BUS="ws://127.0.0.1:9/")
    assert proc.returncode == 0, proc.stderr
    assert '"state": "S4_CLOSED"' in proc.stdout


def test_python_can_configuration_file_names_the_bus(line: NodeLine, tmp_path: Path) -> None:
    canrc = line.home / ".canrc"
    canrc.write_text(f"[default]\ninterface = remote\nchannel = {line.url}\n")
    try:
        proc = line.master("status")
    finally:
        canrc.unlink()
    assert proc.returncode == 0, proc.stderr
    assert "state S4_CLOSED" in proc.stdout


def test_no_answer_names_node_and_bus(line: NodeLine) -> None:
    proc = line.master("--bus", line.url, "--node-id", "0x21", "--sdo-timeout", "0.3",
                       "status")
    assert proc.returncode == svamaster.EXIT_ERROR
    err = proc.stderr
    assert f"no answer from node 0x21 on {line.url}" in err, err
    assert "is svanode running? right --node-id? node STOPPED?" in err
    # canopen's own ERROR lines ("Transfer aborted by client") are not repeated at the user
    assert "Transfer aborted" not in err and "Traceback" not in err, err


def test_refusal_names_the_state(line: NodeLine) -> None:
    proc = line.master("--bus", line.url, "hold")  # HOLD while closed: refused
    assert proc.returncode == svamaster.EXIT_REFUSED
    assert "not allowed in the present state: S4_CLOSED (NOT_ALLOWED_IN_STATE)" in proc.stderr


def test_status_into_a_closed_pipe(line: NodeLine) -> None:
    rc, err = run_stdout_closed("svamaster", "--bus", line.url, "status", env=line.env())
    assert rc == 0
    assert_clean(err)


def test_status_piped_to_head(line: NodeLine) -> None:
    command = (f"set -o pipefail; {sys.executable} -m sva.cli.svamaster --bus {line.url} "
               "status | head -1")
    proc = subprocess.run(["bash", "-c", command], env=line.env(), capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("node 0x20  NMT OPERATIONAL") and proc.stdout.count("\n") == 1
    assert_clean(proc.stderr)


def test_monitor_ends_when_its_reader_goes(line: NodeLine) -> None:
    # no --duration: only the closed pipe can end it (bounded by run_stdout_closed's timeout)
    rc, err = run_stdout_closed("svamaster", "monitor", "--bus", line.url, env=line.env())
    assert rc == 0
    assert_clean(err)


def test_readme_commands_with_sva_bus(line: NodeLine) -> None:
    # README, svamaster section: with SVA_BUS exported, the lines without --bus
    opened = line.master("open", SVA_BUS=line.url)
    assert opened.returncode == 0, opened.stderr
    assert opened.stdout.startswith("open: S5_OPEN after")
    closed = line.master("close", "--timeout", "30", SVA_BUS=line.url)
    assert closed.returncode == 0, closed.stderr
    assert closed.stdout.startswith("close: S4_CLOSED after")


def test_node_log_has_no_library_chatter(line: NodeLine) -> None:
    # the SDO uploads of the status calls above were served at canopen's INFO level
    # ("Expedited upload for 0x...") which stays below WARNING without -v
    assert line.master("--bus", line.url, "status").returncode == 0
    text = line.log.read_text()
    assert "svanode: node 0x20" in text
    assert "Expedited upload" not in text and "canopen." not in text, text
