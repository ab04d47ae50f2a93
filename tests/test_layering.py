"""Import layering: each package imports only the layers below it (checked on the source).

    profile      <- everything                (imports nothing of the project)
    config       <- plant, firmware, world, ... (imports nothing but itself)
    plant        <- world; twin uses its kinematics and friction laws (pure, shared design laws)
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
#: What the firmware may use of the plant: the laws the real actuator's datasheet gives and
#: its twin shares (geometry; the friction laws: seat shape, friction ageing), pure functions
#: of numbers. The plant's modules that hold its true parameters or state are off limits.
PLANT_SHARED = {"kinematics", "friction"}
PLANT_STATE = {f"plant.{p.stem}" for p in (SRC / "plant").glob("*.py")
               if p.stem not in PLANT_SHARED | {"__init__"}}
#: package -> packages it must not import (``sva.`` prefix implied; a dotted name forbids that
#: module only).
FORBIDDEN: dict[str, set[str]] = {
    "profile": {"bus", "cli", "config", "control", "firmware", "master", "node", "plant",
                "redundancy", "sim", "twin", "world"},
    "config": {"bus", "cli", "control", "firmware", "master", "node", "plant", "redundancy",
               "sim", "twin", "world"},
    "plant": {"bus", "cli", "control", "firmware", "master", "node", "redundancy", "sim",
              "twin", "world"},
    **{pkg: {"world", "sim", "node", "master", "bus", "cli", *PLANT_STATE} for pkg in FIRMWARE},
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


def test_the_firmware_may_use_only_the_shared_laws_of_the_plant() -> None:
    assert {"plant.model", "plant.load"} <= PLANT_STATE
    assert not {f"plant.{p}" for p in PLANT_SHARED} & PLANT_STATE
    for name in PLANT_SHARED:  # they reach no plant state through an import of their own
        used = {i.removeprefix("sva.") for i in _imports(SRC / "plant" / f"{name}.py")}
        assert not {u for u in used if u.startswith("plant.")} & PLANT_STATE
        assert all(u.startswith(("config", "plant")) for u in used)
