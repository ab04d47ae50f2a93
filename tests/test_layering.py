"""Import layering: each package imports only the layers below it (checked on the source).

    profile      <- everything                (imports nothing of the project)
    config       <- plant, firmware, world, ... (imports nothing but itself)
    plant        <- world; twin uses its kinematics (pure geometry)
    firmware (firmware, control, twin, redundancy): no world, sim, node, master, bus, cli
    world        <- sim, cli                  (plant + sensors; the firmware's I/O contract)
    node         : no world, sim, master, cli (the firmware and its I/O are handed to it)
    master       : no node internals, no world, sim, firmware
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "sva"
FIRMWARE = {"firmware", "control", "twin", "redundancy"}
#: package -> packages it must not import (``sva.`` prefix implied; a dotted name forbids that
#: module only).
FORBIDDEN: dict[str, set[str]] = {
    "profile": {"bus", "cli", "config", "control", "firmware", "master", "node", "plant",
                "redundancy", "sim", "twin", "world"},
    "config": {"bus", "cli", "control", "firmware", "master", "node", "plant", "redundancy",
               "sim", "twin", "world"},
    "plant": {"bus", "cli", "control", "firmware", "master", "node", "redundancy", "sim",
              "twin", "world"},
    **{pkg: {"world", "sim", "node", "master", "bus", "cli", "plant.model", "plant.load"}
       for pkg in FIRMWARE},
    "world": {"node", "master", "sim", "cli", "bus", "control", "twin", "redundancy",
              "firmware.firmware"},
    "node": {"world", "sim", "master", "cli", "plant"},
    "master": {"node.app", "node.device", "world", "sim", "firmware", "plant", "control",
               "twin", "redundancy"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {name for name in found if name.startswith("sva.")}


def _violations(package: str) -> list[str]:
    bad = []
    for path in sorted((SRC / package).rglob("*.py")):
        for name in sorted(_imports(path)):
            rest = name.removeprefix("sva.")
            for forbidden in FORBIDDEN[package]:
                if rest == forbidden or rest.startswith(forbidden + "."):
                    bad.append(f"{path.relative_to(SRC.parent)} imports {name}")
    return bad


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_the_layers_below_it(package: str) -> None:
    assert (SRC / package).is_dir()
    assert _violations(package) == []


def test_the_checker_finds_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "m.py"
    bad.write_text("from sva.world import World\nimport sva.sim.actuator\n")
    assert _imports(bad) >= {"sva.world", "sva.world.World", "sva.sim.actuator"}


def test_every_package_has_rules() -> None:
    packages = {p.name for p in SRC.iterdir() if (p / "__init__.py").exists()}
    assert packages - set(FORBIDDEN) <= {"bus", "cli", "sim"}  # the top of the stack
