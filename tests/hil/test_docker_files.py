"""Static checks of docker/Dockerfile and docker/compose.yaml (no Docker engine here).

The YAML must parse, every service's command must parse with the tool's own argument parser,
the hub must stay on loopback with the node and master in its network namespace, and the
vcan variant must use the host's network and a SocketCAN bus.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from sva.bus import is_loopback_host, parse_bus_spec

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
TOOLS = {"svanode", "svahub", "svamaster"}


def _dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    text = (DOCKER / "Dockerfile").read_text()
    text = re.sub(r"\\\n", " ", text)
    out = []
    for raw in text.splitlines():
        line = raw.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def _instructions(name: str) -> list[str]:
    return [rest for word, rest in _dockerfile() if word == name]


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    data = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert isinstance(data, dict)
    return data


def _parse(tool: str, args: list[str]) -> argparse.Namespace:
    assert tool in TOOLS, tool
    try:
        module = importlib.import_module(f"sva.cli.{tool}")
    except ImportError:
        pytest.skip(f"{tool} is not available")
    parser = module.build_parser()
    try:
        return parser.parse_args(args)
    except SystemExit as exc:  # argparse reports the error on stderr
        raise AssertionError(f"{tool} {args} does not parse") from exc


def _entrypoint() -> str:
    (entry,) = _instructions("ENTRYPOINT")
    return json.loads(entry)[0]


def test_dockerfile_base_eds_and_entrypoint() -> None:
    assert _instructions("FROM") == ["python:3.11-slim"]
    workdir = _instructions("WORKDIR")[-1]
    copies = [c.split() for c in _instructions("COPY")]
    assert ["eds", "./eds"] in copies and workdir == "/app"  # -> /app/eds/sva.eds
    assert any("SVA_EDS=/app/eds/sva.eds" in env.split() for env in _instructions("ENV"))
    assert _entrypoint() == "svanode"
    pyproject = (ROOT / "pyproject.toml").read_text()
    for tool in TOOLS:  # the console scripts the image's entrypoints name
        assert f'{tool} = "sva.cli.{tool}:main"' in pyproject, tool
    # The default command parses; the sources copied in exist.
    (cmd,) = _instructions("CMD")
    args = _parse("svanode", json.loads(cmd))
    assert parse_bus_spec(args.bus).is_hub
    for copy in copies:
        for src in copy[:-1]:
            assert (ROOT / src).exists(), src


def test_dockerfile_copies_the_targets_of_its_symlinks() -> None:
    # eds/sva.eds is a relative symlink into src/ (the package data): COPY keeps it a
    # symlink, so its target must be inside something the image copies too.
    sources = [ROOT / src for copy in _instructions("COPY") for src in copy.split()[:-1]]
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
    copied = {src for copy in _instructions("COPY") for src in copy.split()[:-1]}
    assert copied and copied <= kept, copied - kept


def test_compose_hub_variant_stays_on_loopback(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert {"hub", "node", "master"} <= set(services)
    hub = services["hub"]
    hub_args = _parse(hub["entrypoint"][0], hub["command"])
    assert hub["entrypoint"] == ["svahub"] and is_loopback_host(hub_args.host)
    assert "ports" not in hub  # the hub is for processes on one machine only
    assert str(hub_args.port) in " ".join(hub["healthcheck"]["test"])
    for name in ("node", "master"):
        service = services[name]
        assert service["network_mode"] == "service:hub", name
        assert "profiles" not in service
        tool = (service.get("entrypoint") or [_entrypoint()])[0]
        args = _parse(tool, service["command"])
        spec = parse_bus_spec(args.bus)
        assert spec.is_hub and f":{hub_args.port}/" in str(spec.channel), spec
        assert args.node_id == 0x20
    node_args = _parse("svanode", services["node"]["command"])
    assert node_args.test_mode
    assert _parse("svamaster", services["master"]["command"]).command == "monitor"


def test_compose_vcan_profile_uses_host_network(compose: dict[str, Any]) -> None:
    services = compose["services"]
    vcan = {name: s for name, s in services.items() if "vcan" in s.get("profiles", [])}
    assert set(vcan) == {"node-vcan", "master-vcan"}
    for name, service in vcan.items():
        assert service["network_mode"] == "host", name
        tool = (service.get("entrypoint") or [_entrypoint()])[0]
        args = _parse(tool, service["command"])
        spec = parse_bus_spec(args.bus)
        assert (spec.interface, spec.channel) == ("socketcan", "vcan0"), spec


def test_compose_builds_the_image_from_the_repository(compose: dict[str, Any]) -> None:
    for name, service in compose["services"].items():
        build = service["build"]
        assert (DOCKER / build["context"] / build["dockerfile"]).resolve() == (
            DOCKER / "Dockerfile"
        ), name
        assert service["image"] == "sva-twin:latest"
        assert service["init"] is True  # signals reach the tool, which exits 0 on SIGTERM


def _env() -> dict[str, str]:
    env: dict[str, str] = {}
    for args in _instructions("ENV"):
        for word in args.split():
            key, _, value = word.partition("=")
            env[key] = value
    return env


def test_svanode_saves_into_a_state_volume_the_user_owns(compose: dict[str, Any]) -> None:
    """The user has no home: without SVA_STATE_DIR every 0x1010 save would be refused."""
    from sva.cli.svanode import parameter_file
    from sva.node.storage import STATE_DIR_ENV, default_parameter_file

    state = _env()[STATE_DIR_ENV]
    assert state.startswith("/") and json.loads(_instructions("VOLUME")[0]) == [state]
    useradd = next(run for run in _instructions("RUN") if "useradd" in run)
    assert "--no-create-home" in useradd  # hence the state directory
    assert re.search(rf"install -d -o sva -g sva -m 0700 {re.escape(state)}(\s|$)", useradd)
    assert _instructions("USER") == ["sva"]
    volumes = set(compose.get("volumes") or {})
    mounted = []
    for name in ("node", "node-vcan"):
        service = compose["services"][name]
        args = _parse("svanode", service["command"])
        assert args.node_id == 0x20 and parameter_file(args) is not None  # saving is on
        assert default_parameter_file(args.node_id, {STATE_DIR_ENV: state}) == \
            Path(state) / "node-0x20.json"
        (mount,) = [v for v in service["volumes"] if v.split(":")[1] == state]
        mounted.append(mount.split(":")[0])
    assert len(set(mounted)) == 2 and set(mounted) <= volumes  # one volume per node process
