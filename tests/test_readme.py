"""The README's commands, run as written.

Every command of the README's fenced shell blocks (``sh``) and every ``$ command`` of its
``text`` blocks (the ones that show real output) has an entry in :data:`COMMANDS` saying how it
is run here: in a scratch directory with the tools on PATH (``bash -c`` the line as written),
bounded (started, waited for, stopped with the signal a person would send), against the node
the README's own lines start (``svahub`` on its default port, ``svanode --bus
ws://127.0.0.1:54701/ --node-id 0x20 --test-mode``), or skipped with the reason. A command
without an entry fails the test (so does an entry the README no longer has). The shown outputs
are compared with what the command prints now: exactly where nothing varies, by shape
(numbers and the listed words may differ) where the simulation's noise shows.

The one rewrite: when something else on this machine holds the hub's default port 54701, the
hub runs on a free port and ``ws://127.0.0.1:54701/`` (and ``--bus hub``) name that one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from cli import toolproc  # the children's environment, shared with tests/cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SRC = ROOT / "src"
TIMEOUT = 90.0  # one command: an interpreter start, imports and a stroke on a loaded machine
HUB_URL = "ws://127.0.0.1:54701/"
TOOLS = ("svasim", "svanode", "svamaster", "svahub")


# --------------------------------------------------------------------------------------------
# The README's commands
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Shown:
    """A ``$ command`` of a text block and the output under it."""

    command: str
    output: list[str]
    line: int


def _blocks(text: str) -> Iterator[tuple[str, int, str]]:
    for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.M | re.S):
        yield m.group(1), text[:m.start()].count("\n") + 2, m.group(2)


def shell_commands(text: str) -> list[tuple[str, int]]:
    """Each command of the ``sh`` blocks (comments dropped, ``a; b`` split), with its line."""
    found = []
    for lang, first, body in _blocks(text):
        if lang not in ("sh", "bash", "shell", "console"):
            continue
        for n, raw in enumerate(body.splitlines()):
            line = re.sub(r"(^|\s)#.*$", "", raw).strip()
            found.extend((part.strip(), first + n) for part in line.split("; ") if part.strip())
    return found


def shown_outputs(text: str) -> list[Shown]:
    """The ``$ command`` lines of the ``text`` blocks, each with the lines up to the next."""
    found: list[Shown] = []
    for lang, first, body in _blocks(text):
        if lang != "text":
            continue
        for n, line in enumerate(body.splitlines()):
            if line.startswith("$ "):
                command = re.sub(r"\s#.*$", "", line[2:]).strip()
                found.append(Shown(command, [], first + n))
            elif found and found[-1].line >= first:
                found[-1].output.append(line)
    return found


# --------------------------------------------------------------------------------------------
# How each is run
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    """Run here: ``bash -c`` the command in the scratch directory (``where``: "local" needs
    nothing, "node" runs once the README's hub and node are up). ``status``: the expected
    exit status; ``check``: text the output must contain; ``forms``: the concrete commands a
    template line stands for (``[TYPE]``, ``a|b``)."""

    where: str = "local"
    status: int = 0
    check: tuple[str, ...] = ()
    forms: tuple[str, ...] = ()


@dataclass(frozen=True)
class Bounded:
    """A command that runs until stopped: started, ready when ``ready`` appears in its
    output, then sent ``stop`` (SIGTERM as docker stop / kill, SIGINT as Ctrl-C); it must end
    with status 0."""

    ready: str
    where: str = "local"
    stop: int = signal.SIGTERM


@dataclass(frozen=True)
class Skip:
    reason: str


@dataclass(frozen=True)
class Compare:
    """How a shown output is checked: ``exact``; ``shape``: line by line, word by word, where
    numbers, times, the words in ``varies`` and those matching ``pattern`` may differ;
    ``json``: the same keys with values of the same types; ``started``: a command that runs
    until stopped, started, sent ``stop`` once ``ready`` is in its output, then compared by
    shape; ``dump`` and ``logger``: each line has the shape of a frame."""

    mode: str = "exact"
    varies: frozenset[str] = field(default_factory=frozenset)
    pattern: str = ""
    ready: str = ""
    stop: int = signal.SIGINT


NODE = "node"
SVAMASTER = Run(where=NODE)
#: Every command of the README, by its text.
COMMANDS: dict[str, Run | Bounded | Skip] = {
    "scripts/demo.sh": Skip("the whole demo (bootstrap.sh, then about a minute of svasim, "
                            "svahub, svanode and svamaster steps): .ci/run runs it as written "
                            "after this suite"),
    "scripts/test.sh": Skip("this test suite itself"),
    "svasim run paper-1 --report report.json --plot out.png": Run(
        check=("scenario paper-1: 250 s simulated",)),
    "svasim run my-scenario.yaml --config my-actuator.yaml --seed 4": Run(
        check=("scenario my-scenario",)),
    "svasim list": Run(check=("paper-1", "healthy-1h")),
    "svasim config > actuator.yaml": Run(),
    "svasim validate my-scenario.yaml": Run(check=("my-scenario.yaml: valid scenario",)),
    "svasim --version": Run(check=("svasim ", "python-can", "canopen")),
    "svanode --bus vcan0 --node-id 0x20": Run(
        status=1, check=("scripts/setup-vcan.sh", "svahub")),  # no SocketCAN in this kernel
    "svahub &": Bounded(ready=HUB_URL),  # the hub the svanode and svamaster lines use
    "svanode --bus ws://127.0.0.1:54701/ --node-id 0x20 --test-mode": Bounded(
        ready="svanode: node 0x20 on ", where=NODE),  # also the node of the svamaster lines
    "svanode --bus virtual --node-id 0x20 --speed 10 --duration 60": Bounded(
        ready="svanode: node 0x20 on Virtual bus"),
    "svanode -i socketcan -c can0 --config site.yaml --eds eds/sva.eds": Skip(
        "a site's SocketCAN can0 and its configuration file (site.yaml)"),
    "svahub": Bounded(ready=HUB_URL),
    "svahub --port 0 --max-clients 8": Bounded(ready="ws://127.0.0.1:"),
    "svanode --bus hub --reconnect-timeout 30": Bounded(
        ready="unconfigured", where=NODE),  # no --node-id: an LSS node beside 0x20
    "svamaster --bus ws://127.0.0.1:54701/ open": SVAMASTER,
    "export SVA_BUS=ws://127.0.0.1:54701/": Run(where=NODE),  # the lines after it use it
    "svamaster close --timeout 30": SVAMASTER,
    "svamaster esd": SVAMASTER,
    "svamaster preload": SVAMASTER,
    "svamaster hold": Run(where=NODE, status=3, check=("refused",)),  # closed: nothing to hold
    "svamaster reset": Run(where=NODE, status=3, check=("refused",)),  # no fault to reset
    "svamaster goto 45": SVAMASTER,
    "svamaster status --json": Run(where=NODE, check=('"state": "S',)),
    "svamaster status --estimates": Run(where=NODE, check=("eta open", "var")),
    "svamaster monitor --duration 20": Bounded(ready="deg", where=NODE, stop=signal.SIGINT),
    "svamaster monitor --json --count 5": Run(where=NODE, check=('"position"',)),
    "svamaster fault inject --sensor position --kind ZERO_VOLT": SVAMASTER,
    "svamaster fault clear --sensor position": SVAMASTER,
    "svamaster nmt start|stop|preop|reset|reset-comm": Run(where=NODE, forms=(
        "svamaster nmt stop", "svamaster nmt preop", "svamaster nmt reset-comm",
        "svamaster nmt reset", "svamaster nmt start")),
    "svamaster sdo read 0x1018 2 [UNSIGNED32]": Run(where=NODE, forms=(
        "svamaster sdo read 0x1018 2", "svamaster sdo read 0x1018 2 UNSIGNED32")),
    "svamaster sdo write 0x1017 0 [UNSIGNED16] 500": Run(where=NODE, forms=(
        "svamaster sdo write 0x1017 0 500", "svamaster sdo write 0x1017 0 UNSIGNED16 500")),
    "svamaster scan": Run(where=NODE, check=("node 0x20",)),
    "svamaster dump --duration 10": Bounded(ready="heartbeat node 0x20", where=NODE,
                                            stop=signal.SIGINT),
    ".venv/bin/python scripts/bench_sim.py": Skip("a benchmark (minutes of CPU); the README's "
                                                  "numbers come from it"),
    ".venv/bin/python scripts/bench_startup.py": Skip("a benchmark (svanode and a bare "
                                                      "LocalNode started again and again)"),
    ".venv/bin/python scripts/bench_node.py": Skip("a benchmark (minutes of CPU); the README's "
                                                   "numbers come from it"),
}

#: Every shown output, by its command: how it is compared. The commands run against the node.
SHOWN: dict[str, Compare | Skip] = {
    "svasim list": Compare(),
    "svasim validate my-scenario.yaml": Compare(),
    "svasim validate my-actuator.yaml": Compare(),
    "svasim validate my-actuator.yaml --kind scenario": Compare(),
    "svanode --bus virtual --node-id 0x20 --speed 10 -q": Compare(
        "started", pattern=r"/\S+/node-0x20\.json", ready="svanode: node 0x20 on "),
    "svahub --port 0 --max-clients 8": Compare(
        "started", pattern=r"ws://127\.0\.0\.1:\d+/", ready="/\nws://127.0.0.1:"),
    # the last refusal, the history, and whether TPDO3 came within the status window vary
    "svamaster status": Compare("shape", frozenset({"ALREADY_THERE", "NONE", "-", "(tpdo)",
                                                    "(sdo)"})),
    "svamaster status --estimates": Compare("shape", frozenset({"ALREADY_THERE", "NONE", "-",
                                                                "(tpdo)", "(sdo)"})),
    # the hub's port; an estimate with its variance ("0.874/7.7e-07")
    "svamaster monitor | head -5": Compare(
        "shape", pattern=r"ws://127\.0\.0\.1:\d+/|[-+.\de]+/[-+.\de]+"),
    "svamaster monitor --json | head -1": Compare("json"),
    "svamaster sdo read 0x1018 2": Compare(),
    "svamaster sdo read 0x1008 0": Compare(),
    "svamaster sdo read 0x6103 1 DOMAIN": Compare("shape", pattern="[0-9a-f]{2}"),
    "svamaster sdo write 0x1017 0 UNSIGNED16 500": Compare(),
    "svamaster sdo read 0x1018 4 --json": Compare(),
    "svamaster sdo write 0x1017 0 UNSIGNED8 999": Compare(),
    "svamaster sdo read 0x3333 0": Compare(),
    "svamaster scan": Compare(),
    "svamaster dump --duration 4": Compare("dump"),
    "python -m can.logger -i remote -c ws://127.0.0.1:54777/": Compare("logger"),
}


# --------------------------------------------------------------------------------------------
# Running them
# --------------------------------------------------------------------------------------------


class Shell:
    """A scratch directory with the tools (this source tree) on PATH, as a person's shell."""

    def __init__(self, home: Path, hub_url: str = HUB_URL) -> None:
        self.home = home
        self.cwd = home / "work"
        self.cwd.mkdir(exist_ok=True)
        self.hub_url = hub_url
        bin_dir = home / "bin"
        bin_dir.mkdir(exist_ok=True)
        for tool in TOOLS:  # what pip's console scripts are (logger names included)
            _script(bin_dir / tool, f"#!{sys.executable}\nimport sys\n"
                    f"from sva.cli.{tool} import main\nsys.exit(main())")
        _script(bin_dir / "python", f'#!/bin/sh\nexec "{sys.executable}" "$@"')
        self.env = toolproc.tool_env(home, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
        # the README's names for your own files
        (self.cwd / "my-scenario.yaml").write_text(SCENARIO)
        (self.cwd / "my-actuator.yaml").write_text("controller:\n  max_speed_rpm: 2500\n")

    def rewrite(self, command: str) -> str:
        if self.hub_url == HUB_URL:
            return command
        return command.replace(HUB_URL, self.hub_url).replace("--bus hub", f"--bus "
                                                              f"{self.hub_url}")

    def run(self, command: str) -> subprocess.CompletedProcess[str]:
        assert shutil.which("bash") is not None
        return subprocess.run(["bash", "-c", self.rewrite(command)], cwd=self.cwd, env=self.env,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=TIMEOUT, check=False)

    @contextlib.contextmanager
    def started(self, command: str, ready: str) -> Iterator[subprocess.Popen[bytes]]:
        """``command`` running (``exec``: signals reach the tool), once ``ready`` is in its
        output; stopped (killed if it must) at the end."""
        log = self.home / f"bg-{time.monotonic_ns()}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(["bash", "-c", "exec " + self.rewrite(command)],
                                    cwd=self.cwd, env=self.env, stdin=subprocess.DEVNULL,
                                    stdout=out, stderr=subprocess.STDOUT)
        try:
            if not toolproc.wait_for_text(log, ready, proc):
                pytest.fail(f"{command}: {ready!r} not seen: {log.read_text()}")
            proc.log = log  # type: ignore[attr-defined]
            yield proc
        finally:
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.wait(TIMEOUT)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _script(path: Path, text: str) -> None:
    path.write_text(text + "\n")
    path.chmod(0o755)


def _port_free(port: int) -> bool:
    """Whether svahub could listen on ``port``: bound as its server binds (SO_REUSEADDR), so
    that connections of an earlier test still in TIME_WAIT do not count as taken."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _stop(proc: subprocess.Popen[bytes], sig: int) -> int:
    proc.send_signal(sig)
    return proc.wait(TIMEOUT)


def _ready_hub(shell: Shell) -> contextlib.AbstractContextManager[subprocess.Popen[bytes]]:
    """The README's ``svahub &`` (on a free port if 54701 is taken here)."""
    if not _port_free(54701):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        shell.hub_url = f"ws://127.0.0.1:{port}/"
        return shell.started(f"svahub --port {port}", shell.hub_url)
    return shell.started("svahub", HUB_URL)


# --------------------------------------------------------------------------------------------
# The tests
# --------------------------------------------------------------------------------------------
TEXT = README.read_text(encoding="utf-8")
SCENARIO = ("name: my-scenario\nduration: 30\n"
            "cycle: {start: 1, open_dwell: 3, close_dwell: 3, count: 1}\n")


def test_every_command_is_classified() -> None:
    written = {cmd for cmd, _ in shell_commands(TEXT)}
    unclassified = sorted(written - set(COMMANDS))
    assert not unclassified, f"README commands without an entry in COMMANDS: {unclassified}"
    assert not sorted(set(COMMANDS) - written), "entries the README no longer has"
    shown = {s.command for s in shown_outputs(TEXT)}
    assert not sorted(shown - set(SHOWN)), "shown outputs without an entry in SHOWN"
    assert not sorted(set(SHOWN) - shown), "SHOWN entries the README no longer has"
    for cmd, how in COMMANDS.items():
        if isinstance(how, Run) and ("|" in cmd or "[" in cmd):
            assert how.forms, f"{cmd}: a template needs its forms"


def test_each_tool_has_a_section_with_real_output() -> None:
    sections = dict(re.findall(r"^## (\w+)\n(.*?)(?=^## |\Z)", TEXT, re.M | re.S))
    for tool in TOOLS:
        assert tool in sections, f"no '## {tool}' section"
        commands = [s for s in shown_outputs(sections[tool]) if s.command.startswith(tool)]
        assert commands and all(s.output for s in commands), f"## {tool}: no real output shown"


def _check(how: Run, command: str, out: subprocess.CompletedProcess[str]) -> None:
    text = out.stdout + out.stderr
    assert out.returncode == how.status, f"{command}: exit {out.returncode}\n{text}"
    for words in how.check:
        assert words in text, f"{command}: {words!r} not in\n{text}"


def _local(kind: type) -> list[str]:
    return [c for c, how in COMMANDS.items() if isinstance(how, kind) and how.where == "local"]


@pytest.fixture
def shell(tmp_path: Path) -> Shell:
    return Shell(tmp_path)


@pytest.mark.parametrize("command", _local(Run))
def test_local_commands_run_as_written(command: str, shell: Shell) -> None:
    how = COMMANDS[command]
    assert isinstance(how, Run)
    _check(how, command, shell.run(command))
    if command.startswith("svasim config >"):  # the dump reloads as a valid configuration
        again = shell.run("svasim validate actuator.yaml --kind actuator")
        assert again.returncode == 0, again.stderr
    if command.startswith("svasim run paper-1"):
        assert (shell.cwd / "out.png").read_bytes()[:4] == b"\x89PNG"
        assert json.loads((shell.cwd / "report.json").read_text())["scenario"] == "paper-1"


@pytest.mark.parametrize("command", _local(Bounded))
def test_local_servers_run_and_stop_cleanly(command: str, shell: Shell) -> None:
    how = COMMANDS[command]
    assert isinstance(how, Bounded)
    if how.ready == HUB_URL and not _port_free(54701):
        pytest.skip("port 54701 is taken on this machine (the hub's default)")
    with shell.started(command.removesuffix(" &"), how.ready) as proc:
        assert _stop(proc, how.stop) == 0


def _compare(shown: Shown, how: Compare, out: subprocess.CompletedProcess[str]) -> None:
    got = (out.stdout + out.stderr).splitlines()
    expected = [line for line in shown.output if line.strip()]
    where = f"README line {shown.line}: {shown.command}"
    if how.mode == "exact":
        assert got == expected, f"{where}\n{got}"
    elif how.mode == "shape":
        assert len(got) == len(expected), f"{where}\n{got}"
        for want, line in zip(expected, got, strict=True):
            assert _shape(want, how) == _shape(line, how), f"{where}\n{line}"
    elif how.mode == "json":
        (line,) = got
        want, have = json.loads(expected[0]), json.loads(line)
        assert {k: type(v) for k, v in want.items()} == {k: type(v) for k, v in have.items()}


_NUMBER = re.compile(r"^[-+]?(0x[0-9A-Fa-f]+|\d+(\.\d+)?(e[-+]?\d+)?)[,)]?$")
_TIME = re.compile(r"^\d{4}-\d\d-\d\d$|^\d\d:\d\d:\d\d,\d+$")  # a log line's time stamp


def _shape(line: str, how: Compare) -> list[str]:
    def varies(tok: str) -> bool:
        return bool(_NUMBER.match(tok) or _TIME.match(tok) or tok in how.varies
                    or (how.pattern and re.fullmatch(how.pattern, tok)))

    return ["#" if varies(tok) else tok for tok in line.split()]


def _node_session(shell: Shell) -> Iterator[tuple[str, object]]:
    """What the README's svanode and svamaster lines do, in its order, one at a time."""
    for command, how in COMMANDS.items():
        if getattr(how, "where", None) == NODE:
            yield command, how


def test_the_node_commands_run_as_written(tmp_path: Path) -> None:
    """svahub, the README's node on it, then every svamaster line in the README's order,
    and the shown outputs compared with what the commands print now."""
    shell = Shell(tmp_path)
    with _ready_hub(shell):
        node_line = "svanode --bus ws://127.0.0.1:54701/ --node-id 0x20 --test-mode"
        with shell.started(node_line, "svanode: node 0x20 on "):
            for command, how in _node_session(shell):
                if command == node_line:
                    continue
                if command.startswith("export "):
                    name, _, value = command.removeprefix("export ").partition("=")
                    shell.env[name] = shell.rewrite(value)
                elif isinstance(how, Bounded):
                    with shell.started(command, how.ready) as proc:
                        assert _stop(proc, how.stop) == 0, command
                elif isinstance(how, Run):
                    for form in how.forms or (command,):
                        _check(how, form, shell.run(form))
            shell.env.pop("SVA_BUS", None)
            shell.env["SVA_BUS"] = shell.hub_url
            _shown_outputs(shell)


def _shown_outputs(shell: Shell) -> None:
    # The state the README's status shows: closed, after a refused close (the last refusal).
    shell.run("svamaster close")
    for shown in shown_outputs(TEXT):
        how = SHOWN[shown.command]
        assert isinstance(how, Compare)
        if how.mode == "started":
            with shell.started(shown.command, how.ready) as proc:
                assert _stop(proc, how.stop) == 0, shown.command
                log = proc.log.read_text()  # type: ignore[attr-defined]
            _compare(shown, dataclasses.replace(how, mode="shape"),
                     subprocess.CompletedProcess(shown.command, 0, log, ""))
            continue
        if how.mode == "logger":
            command = shown.command.replace("ws://127.0.0.1:54777/", shell.hub_url)
            with shell.started(command, "Timestamp:") as proc:
                log = proc.log.read_text()  # type: ignore[attr-defined]
                assert log.startswith("Connected to RemoteBus: sva CAN hub"), log
                _stop(proc, signal.SIGINT)
            continue
        out = shell.run(shown.command)
        if how.mode == "dump":
            lines = out.stdout.splitlines()
            frame = re.compile(r"^\(\d+\.\d+\) [0-9A-F]{3} \[\d\]( [0-9A-F]{2})* +\S")
            assert lines and all(frame.match(line) for line in lines), out.stdout
            assert any("heartbeat node 0x20 OPERATIONAL" in line for line in lines)
            continue
        _compare(shown, how, out)
