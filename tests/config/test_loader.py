"""Configuration: YAML into frozen validated dataclasses; errors name the key and the line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from sva.config.field import load_field
from sva.config.loader import ConfigError, load_file, load_text, to_plain
from sva.config.schema import ActuatorConfig, PlantParams
from sva.profile import Command, FaultKind
from sva.sim.scenario import Scenario, load_scenario


def test_defaults_and_nested_overrides() -> None:
    cfg = load_text(ActuatorConfig, "plant:\n  load:\n    coulomb: 120\nseed: 4\n")
    assert cfg.plant.load.coulomb == 120.0 and cfg.seed == 4
    assert cfg.plant.load.viscous == PlantParams().load.viscous  # untouched default
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 5  # type: ignore[misc]


def test_layering_on_a_base() -> None:
    base = load_text(ActuatorConfig, "plant:\n  load:\n    coulomb: 120\n")
    cfg = load_text(ActuatorConfig, "plant:\n  load:\n    viscous: 5\n", base=base)
    assert (cfg.plant.load.coulomb, cfg.plant.load.viscous) == (120.0, 5.0)


@pytest.mark.parametrize(("text", "line", "key", "words"), [
    ("seed: 1\nplant:\n  load:\n    coulom: 3\n", 4, "plant.load.coulom", "unknown key"),
    ("plant:\n  pump:\n    eta_ref: 1.7\n", 3, "plant.pump", "eta_ref"),
    ("plant:\n  pump:\n    eta_ref: high\n", 3, "plant.pump.eta_ref", "expected a number"),
    ("controller:\n  plant_substeps: 2.5\n", 2, "controller.plant_substeps", "integer"),
    ("plant:\n  kinematics:\n    kind: gear\n", 3, "plant.kinematics.kind", "not one of"),
    ("seed: 1\nseed: 2\n", 2, "seed", "duplicate"),
    ("plant: [1, 2]\n", 1, "plant", "expected a mapping"),
    ("plant:\n  load: {coulomb: 1\n", 3, "", "YAML syntax error"),
])
def test_malformed_config_names_key_and_line(text: str, line: int, key: str,
                                             words: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_text(ActuatorConfig, text, source="cfg.yaml")
    err = info.value
    assert err.line == line and err.key == key and words in str(err)
    assert str(err).startswith(f"cfg.yaml:{line}:")


def test_scenario_schema_and_enums(tmp_path: Path) -> None:
    f = tmp_path / "s.yaml"
    f.write_text("duration: 10\ncommands:\n  - {t: 1, command: GOTO, target: 40}\n"
                 "faults:\n  - {t: 2, sensor: torque, kind: BIAS, value: 3, until: 4}\n")
    sc = load_scenario(f)
    assert sc.commands[0].command == Command.GOTO and sc.commands[0].target == 40.0
    assert sc.faults[0].kind == FaultKind.BIAS and sc.faults[0].until == 4.0


@pytest.mark.parametrize(("text", "key", "words"), [
    ("commands: []\n", "", "duration"),
    ("duration: 5\nfaults:\n  - {t: 2, sensor: valve, kind: BIAS}\n", "faults[0].sensor",
     "not one of"),
    ("duration: 5\nfaults:\n  - {t: 2, sensor: torque, kind: MELTED}\n", "faults[0].kind",
     "not a valid FaultKind"),
    ("duration: 5\ncommands:\n  - {t: 1, command: GOTO}\n", "commands[0]", "GOTO needs"),
])
def test_bad_scenarios(tmp_path: Path, text: str, key: str, words: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(f)
    assert info.value.key == key and words in str(info.value)


def test_builtin_scenarios_load() -> None:
    for name in ("paper-1", "paper-2", "healthy-1h"):
        assert isinstance(load_scenario(name), Scenario)
    with pytest.raises(ConfigError, match="not a built-in"):
        load_scenario("paper-9")


def test_dumped_defaults_reload_identically(tmp_path: Path) -> None:
    import yaml

    f = tmp_path / "defaults.yaml"
    f.write_text(yaml.safe_dump(to_plain(ActuatorConfig())))
    assert load_file(ActuatorConfig, f) == ActuatorConfig()


@pytest.mark.parametrize("name", ["missing.yaml", "a-directory"])
def test_an_unreadable_file_is_a_config_error_naming_it(tmp_path: Path, name: str) -> None:
    (tmp_path / "a-directory").mkdir()
    path = tmp_path / name
    for load in (lambda: load_file(ActuatorConfig, path), lambda: load_field(path)):
        with pytest.raises(ConfigError, match="cannot read: ") as info:
            load()
        assert info.value.source == str(path) and info.value.line is None
