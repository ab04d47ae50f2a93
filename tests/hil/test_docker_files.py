"""Checks of docker/Dockerfile, docker/compose.yaml and what they use (no Docker engine here).

Read as a critical reviewer would: an unprivileged user with a home and a writable working
directory; a default command that runs something useful on its own (a node with its own
in-container hub: the script runs here, for real, with this tree's tools); every runtime
dependency pinned (docker/constraints.txt, used by every pip install of the image); compose
services that parse with the tools' own parsers, a hub on loopback only, and no service in
another's network namespace (``network_mode: service:``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import Any

import pytest
import yaml

from cli.toolproc import wait_for_text
from sva.bus import is_loopback_host, parse_bus_spec

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
TOOLS = {"svanode", "svahub", "svamaster", "svasim"}
NODE_WITH_HUB = "sva-node-with-hub"
HUB_PORT = 54701  # the script's default (SVA_HUB_PORT unset)
USER, HOME, WORK = "sva", "/home/sva", "/home/sva/work"
TIMEOUT = 90.0  # interpreter starts with numpy and canopen on a loaded machine


# --------------------------------------------------------------------------------------------
# Reading the files
# --------------------------------------------------------------------------------------------
def _dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    text = (DOCKER / "Dockerfile").read_text()
    text = re.sub(r"\\\n", " ", text)
    out = []
    for raw in text.splitlines():
        line = raw.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), " ".join(rest.split())))
    return out


def _instructions(name: str) -> list[str]:
    return [rest for word, rest in _dockerfile() if word == name]


def _copies() -> list[tuple[list[str], PurePosixPath]]:
    """Each COPY: its sources and its destination resolved against the WORKDIR then."""
    workdir = PurePosixPath("/")
    out = []
    for word, rest in _dockerfile():
        if word == "WORKDIR":
            workdir = workdir / rest
        elif word == "COPY":
            *sources, dest = rest.split()
            out.append((sources, workdir / dest))
    return out


def _env() -> dict[str, str]:
    env: dict[str, str] = {}
    for args in _instructions("ENV"):
        for word in args.split():
            key, _, value = word.partition("=")
            env[key] = value
    return env


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    data = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert isinstance(data, dict)
    return data


def _parse(tool: str, args: list[str]) -> argparse.Namespace:
    assert tool in TOOLS, tool
    module = importlib.import_module(f"sva.cli.{tool}")
    parser = module.build_parser()
    try:
        return parser.parse_args(args)
    except SystemExit as exc:  # argparse reports the error on stderr
        raise AssertionError(f"{tool} {args} does not parse") from exc


def _command(argv: list[str]) -> tuple[str, argparse.Namespace]:
    """The tool a container command runs and its parsed arguments (the node-with-hub script
    passes its arguments to svanode with --bus naming its hub)."""
    if argv[0] == NODE_WITH_HUB:
        return "svanode", _parse("svanode", ["--bus", f"ws://127.0.0.1:{HUB_PORT}/", *argv[1:]])
    return argv[0], _parse(argv[0], argv[1:])


def _cmd() -> list[str]:
    (cmd,) = _instructions("CMD")
    return json.loads(cmd)


# --------------------------------------------------------------------------------------------
# The image
# --------------------------------------------------------------------------------------------
def test_base_image_and_no_entrypoint() -> None:
    assert _instructions("FROM") == ["python:3.11-slim"]
    # No ENTRYPOINT: any tool is a plain command (docker run sva-twin svasim run paper-1).
    assert _instructions("ENTRYPOINT") == []
    pyproject = (ROOT / "pyproject.toml").read_text()
    for tool in TOOLS:  # the console scripts the commands name
        assert f'{tool} = "sva.cli.{tool}:main"' in pyproject, tool


def test_an_unprivileged_user_with_a_home_and_a_writable_work_directory() -> None:
    (useradd,) = [run for run in _instructions("RUN") if "useradd" in run]
    words = shlex.split(useradd.split("&&")[0])
    assert "--create-home" in words and words[words.index("--home-dir") + 1] == HOME
    assert words[-1] == USER and "--uid" in words
    assert re.search(rf"install -d -o {USER} -g {USER} -m 07\d\d {re.escape(WORK)}(\s|$)",
                     useradd)
    steps = [word for word, _ in _dockerfile()]
    assert _instructions("USER") == [USER]
    user_at = steps.index("USER")
    assert "RUN" not in steps[user_at:]  # everything installed as root, before
    assert _instructions("WORKDIR")[-1] == WORK  # where the tools run and write
    assert steps.index("WORKDIR", user_at) > user_at and "CMD" in steps[user_at:]
    assert "HOME" not in _env()  # useradd's home is the user's (matplotlib, ~/.canrc)


def test_the_eds_and_the_sources() -> None:
    copies = _copies()
    assert (["eds"], PurePosixPath("/app/eds")) in copies  # -> /app/eds/sva.eds
    assert _env()["SVA_EDS"] == "/app/eds/sva.eds"
    for sources, _ in copies:
        for src in sources:
            assert (ROOT / src).exists(), src


def test_dockerfile_copies_the_targets_of_its_symlinks() -> None:
    # eds/sva.eds is a relative symlink into src/ (the package data): COPY keeps it a
    # symlink, so its target must be inside something the image copies too.
    sources = [ROOT / src for srcs, _ in _copies() for src in srcs]
    links = [p for src in sources for p in [src, *src.rglob("*")] if p.is_symlink()]
    assert ROOT / "eds" / "sva.eds" in links
    for link in links:
        target = link.resolve()
        assert target.is_file(), link
        assert any(target.is_relative_to(src.resolve()) for src in sources), (link, target)
        assert not Path(os.readlink(link)).is_absolute(), link  # /app is not the checkout


def test_dockerignore_keeps_what_the_build_copies() -> None:
    text = (DOCKER / "Dockerfile.dockerignore").read_text()
    lines = [line.strip() for line in text.splitlines() if line.strip()[:1] not in ("", "#")]
    assert lines[0] == "*"
    kept = {line[1:].rstrip("/") for line in lines if line.startswith("!")}
    copied = {src for srcs, _ in _copies() for src in srcs}
    assert copied and copied <= kept, copied - kept


def test_the_default_command_is_a_node_with_its_own_hub() -> None:
    cmd = _cmd()
    assert cmd[0] == NODE_WITH_HUB
    tool, args = _command(cmd)
    assert tool == "svanode" and args.node_id == 0x20
    script = DOCKER / NODE_WITH_HUB
    assert os.access(script, os.X_OK)  # COPY keeps the mode
    assert ([f"docker/{NODE_WITH_HUB}"], PurePosixPath(f"/usr/local/bin/{NODE_WITH_HUB}")) \
        in _copies()
    # svamaster in the container finds that hub without --bus
    assert parse_bus_spec(_env()["SVA_BUS"]).channel == f"ws://127.0.0.1:{HUB_PORT}/"


def _constraints() -> dict[str, str]:
    pins = {}
    for line in (DOCKER / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep and re.fullmatch(r"[a-z0-9][a-z0-9-]*", name), line
            pins[name] = version
    return pins


def _constraints_module() -> Any:
    spec = importlib.util.spec_from_file_location("docker_constraints",
                                                  DOCKER / "constraints.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_runtime_dependency_is_pinned() -> None:
    pytest.importorskip("packaging")
    gen = _constraints_module()
    pins = _constraints()
    top = gen.top_requirements()
    for req in top:  # pyproject's own ranges hold for the pinned versions
        name = gen.canonical(req.name)
        assert name in pins and req.specifier.contains(pins[name], prereleases=True), req
    # the whole closure, as installed here, and nothing else (the file is not stale)
    assert set(pins) == gen.closure(top)
    header = (DOCKER / "constraints.txt").read_text().splitlines()[:5]
    assert any("docker/constraints.py" in line for line in header)  # how to refresh it


def test_every_pip_install_uses_the_constraints() -> None:
    installs = [run for run in _instructions("RUN") if "pip install" in run]
    assert len(installs) >= 1
    for run in installs:
        assert "--constraint docker/constraints.txt" in run, run
    steps = _dockerfile()
    first_install = next(i for i, (w, r) in enumerate(steps) if "pip install" in r)
    copied_at = next(i for i, (w, r) in enumerate(steps)
                     if w == "COPY" and "docker/constraints.txt" in r)
    assert copied_at < first_install
    assert any("'.[plot]'" in run for run in installs)  # svasim --plot works in the image


# --------------------------------------------------------------------------------------------
# The default command, run here
# --------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _nothing_listens(port: int) -> bool:
    """No server on the port (binding it may still fail: closed connections in TIME_WAIT)."""
    try:
        socket.create_connection(("127.0.0.1", port), 2.0).close()
    except ConnectionRefusedError:
        return True
    return False


@contextlib.contextmanager
def _node_with_hub(tmp_path: Path, *args: str) -> Iterator[tuple[subprocess.Popen[str], int,
                                                                  dict[str, str]]]:
    """docker/sva-node-with-hub ARGS with this tree's tools on PATH (as the image's console
    scripts), on a free port; yields it once the node is up, the port and the environment."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in TOOLS:
        script = bin_dir / tool
        script.write_text(f"#!{sys.executable}\nimport sys\nfrom sva.cli.{tool} import main\n"
                          "sys.exit(main())\n")
        script.chmod(0o755)
    (bin_dir / "python").write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    (bin_dir / "python").chmod(0o755)
    port = _free_port()
    src = str(ROOT / "src")
    env = {k: v for k, v in os.environ.items() if k != "SVA_BUS" and not k.startswith("CAN_")}
    env.update(PATH=f"{bin_dir}{os.pathsep}{env['PATH']}", HOME=str(tmp_path),
               SVA_STATE_DIR=str(tmp_path / "state"), SVA_HUB_PORT=str(port),
               PYTHONPATH=os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p),
               PYTHONUNBUFFERED="1")
    log = tmp_path / "out.log"
    with log.open("w") as out:
        proc = subprocess.Popen(["sh", str(DOCKER / NODE_WITH_HUB), *args], env=env,
                                stdout=out, stderr=subprocess.STDOUT, text=True,
                                stdin=subprocess.DEVNULL)
    try:
        deadline_ok = wait_for_text(log, "svanode: node 0x20 on ", proc, TIMEOUT)
        assert deadline_ok, log.read_text()
        proc.log = log  # type: ignore[attr-defined]
        yield proc, port, env
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_node_with_hub_serves_a_master_and_stops_cleanly(tmp_path: Path) -> None:
    with _node_with_hub(tmp_path, "--node-id", "0x20", "--test-mode") as (proc, port, env):
        url = f"ws://127.0.0.1:{port}/"
        assert f"sva-node-with-hub: hub {url}" in proc.log.read_text()  # type: ignore[attr-defined]
        status = subprocess.run(["svamaster", "status", "--json"], env={**env, "SVA_BUS": url},
                                capture_output=True, text=True, timeout=TIMEOUT, check=False)
        assert status.returncode == 0, status.stderr
        assert json.loads(status.stdout)["state"] == "S4_CLOSED"
        proc.send_signal(signal.SIGTERM)  # docker stop
        assert proc.wait(TIMEOUT) == 0
    assert _nothing_listens(port)  # the hub went with it


def test_node_with_hub_ends_with_the_node(tmp_path: Path) -> None:
    with _node_with_hub(tmp_path, "--node-id", "0x20", "--duration", "1") as (proc, port, _):
        assert proc.wait(TIMEOUT) == 0  # the node's own end, then the hub's
    assert _nothing_listens(port)


# --------------------------------------------------------------------------------------------
# compose
# --------------------------------------------------------------------------------------------
def test_compose_shares_no_network_namespace(compose: dict[str, Any]) -> None:
    for name, service in compose["services"].items():
        mode = str(service.get("network_mode", ""))
        assert not mode.startswith(("service:", "container:")), name
        assert "ports" not in service  # the hub is for processes on one machine only


def test_compose_node_runs_its_own_hub(compose: dict[str, Any]) -> None:
    node = compose["services"]["node"]
    assert "profiles" not in node and node["command"] == _cmd()
    tool, args = _command(node["command"])
    assert tool == "svanode" and args.test_mode and args.node_id == 0x20
    spec = parse_bus_spec(args.bus)
    assert spec.is_hub and is_loopback_host(re.sub(r"^ws://|:\d+/$", "", spec.channel))
    assert str(HUB_PORT) in " ".join(node["healthcheck"]["test"])


def test_compose_every_command_parses(compose: dict[str, Any]) -> None:
    for name, service in compose["services"].items():
        tool, args = _command(service["command"])
        if tool == "svamaster":
            assert args.command == "monitor", name
        if tool == "svasim":
            assert args.cmd == "run" and args.report, name


def test_compose_vcan_profile_uses_host_network(compose: dict[str, Any]) -> None:
    services = compose["services"]
    vcan = {name: s for name, s in services.items() if "vcan" in s.get("profiles", [])}
    assert set(vcan) == {"node-vcan", "master-vcan"}
    for name, service in vcan.items():
        assert service["network_mode"] == "host", name
        _, args = _command(service["command"])
        spec = parse_bus_spec(args.bus)
        assert (spec.interface, spec.channel) == ("socketcan", "vcan0"), spec


def test_compose_sim_writes_into_a_volume_of_its_working_directory(
        compose: dict[str, Any]) -> None:
    sim = compose["services"]["sim"]
    assert sim["profiles"] == ["sim"]
    (mount,) = sim["volumes"]
    volume, target = mount.split(":")
    assert target == WORK and volume in (compose.get("volumes") or {})  # takes sva's owner


def test_compose_builds_the_image_from_the_repository(compose: dict[str, Any]) -> None:
    for name, service in compose["services"].items():
        build = service["build"]
        assert (DOCKER / build["context"] / build["dockerfile"]).resolve() == (
            DOCKER / "Dockerfile"
        ), name
        assert service["image"] == "sva-twin:latest"
        assert service["init"] is True  # signals reach the tool, which exits 0 on SIGTERM


def test_svanode_saves_into_a_state_volume_the_user_owns(compose: dict[str, Any]) -> None:
    """A volume keeps the saved parameters across containers (the home does not)."""
    from sva.cli.svanode import parameter_file
    from sva.node.storage import STATE_DIR_ENV, default_parameter_file

    state = _env()[STATE_DIR_ENV]
    assert state.startswith("/") and json.loads(_instructions("VOLUME")[0]) == [state]
    (useradd,) = [run for run in _instructions("RUN") if "useradd" in run]
    assert re.search(rf"install -d -o {USER} -g {USER} -m 0700 {re.escape(state)}(\s|$)",
                     useradd)
    volumes = set(compose.get("volumes") or {})
    mounted = []
    for name in ("node", "node-vcan"):
        service = compose["services"][name]
        _, args = _command(service["command"])
        assert args.node_id == 0x20 and parameter_file(args) is not None  # saving is on
        assert default_parameter_file(args.node_id, {STATE_DIR_ENV: state}) == \
            Path(state) / "node-0x20.json"
        (mount,) = [v for v in service["volumes"] if v.split(":")[1] == state]
        mounted.append(mount.split(":")[0])
    assert len(set(mounted)) == 2 and set(mounted) <= volumes  # one volume per node process
