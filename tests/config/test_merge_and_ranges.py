"""Partial overrides merge into the defaults at every level; every stated range is enforced
with the key, the line and the range; the EDS and the configuration agree on the ranges."""

from __future__ import annotations

import configparser
import dataclasses
from collections.abc import Iterator
from typing import Any

import pytest
import yaml

from sva.config.loader import ConfigError, load_text
from sva.config.schema import STATED_RANGES, ActuatorConfig, StatedRange
from sva.profile import SETTINGS, eds_path
from sva.sim.scenario import scenario_from_text


def _nested(obj: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every dataclass in the tree under ``obj`` (``obj`` too), with its path."""
    yield path, obj
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _nested(value, (*path, f.name))


def _replace(obj: Any, path: tuple[str, ...], name: str, value: Any) -> Any:
    if not path:
        return dataclasses.replace(obj, **{name: value})
    head = path[0]
    return dataclasses.replace(obj, **{head: _replace(getattr(obj, head), path[1:], name,
                                                      value)})


def _a_changed_leaf(obj: Any) -> tuple[str, Any]:
    """A number or flag of ``obj`` and another value it accepts (every dataclass has one)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, bool):
            candidates: list[Any] = [not value]
        elif isinstance(value, int):
            candidates = [value + 1, value - 1]
        elif isinstance(value, float):
            candidates = [value * 0.99, value * 1.01, value + 0.01] if value else [0.01]
        else:
            continue
        for candidate in candidates:
            try:
                dataclasses.replace(obj, **{f.name: candidate})
            except ValueError:
                continue
            return f.name, candidate
    raise AssertionError(f"{type(obj).__name__} has no number to change")  # pragma: no cover


def _yaml(path: tuple[str, ...], name: str, value: Any) -> str:
    doc: dict[str, Any] = {name: value}
    for part in reversed(path):
        doc = {part: doc}
    return yaml.safe_dump(doc)


def _has_leaf(obj: Any) -> bool:
    return any(not dataclasses.is_dataclass(getattr(obj, f.name))
               for f in dataclasses.fields(obj))


#: Every section below the top (one made only of sections, such as ``plant``, is covered
#: through them).
NESTED = [(path, obj) for path, obj in _nested(ActuatorConfig()) if path and _has_leaf(obj)]


@pytest.mark.parametrize(("path", "obj"), NESTED, ids=[".".join(p) for p, _ in NESTED])
def test_one_key_overrides_merge_into_the_defaults(path: tuple[str, ...], obj: Any) -> None:
    name, value = _a_changed_leaf(obj)
    expected = _replace(ActuatorConfig(), path, name, value)
    text = _yaml(path, name, value)
    assert load_text(ActuatorConfig, text) == expected
    # the same override inside a scenario, and on top of a --config base
    sc = scenario_from_text("duration: 5\n" + _yaml(("actuator", *path), name, value))
    assert sc.actuator == expected
    base = ActuatorConfig(seed=7)
    on_base = scenario_from_text("duration: 5\n" + _yaml(("actuator", *path), name, value),
                                 base=base)
    assert on_base.actuator == dataclasses.replace(expected, seed=7)


def test_every_nested_section_is_covered() -> None:
    names = {".".join(p) for p, _ in NESTED}
    assert {"plant.load", "plant.failsafe", "sensors.position", "sensors.torque",
            "sensors.pressure", "controller", "twin", "estimator", "detector"} <= names


def test_the_issue_case_a_sensor_with_one_key() -> None:
    sc = scenario_from_text("duration: 5\nactuator:\n  sensors: {position: {noise_std: 0.05}}\n")
    default = ActuatorConfig().sensors.position
    assert sc.actuator.sensors.position == dataclasses.replace(default, noise_std=0.05)
    assert sc.actuator.sensors.torque == ActuatorConfig().sensors.torque


def test_an_optional_section_takes_its_class_defaults() -> None:
    sc = scenario_from_text("duration: 5\ncycle: {count: 2}\n")
    assert sc.cycle is not None and (sc.cycle.count, sc.cycle.start) == (2, 2.0)


def _leaf_paths(key: str) -> list[tuple[str, ...]]:
    """Where a stated range's key lives in the configuration (``sensors.*`` is every sensor)."""
    head, _, name = key.rpartition(".")
    if head == "sensors.*":
        return [("sensors", s, name) for s in ("position", "torque", "pressure")]
    return [(*head.split("."), name)]


CASES = [(key, path, rng) for key, rng in STATED_RANGES.items() for path in _leaf_paths(key)]


#: Keys that another key bounds: given alongside (after the key, so the lines hold).
COMPANIONS = {("controller", "max_speed_rpm"): "creep_speed_rpm: 100"}


def _text(path: tuple[str, ...], value: float) -> str:
    lines = [f"{'  ' * i}{part}:" for i, part in enumerate(path[:-1])]
    indent = "  " * (len(path) - 1)
    extra = [indent + c for c in [COMPANIONS.get(path[-2:])] if c]
    return "\n".join(["seed: 1", *lines, f"{indent}{path[-1]}: {value!r}", *extra]) + "\n"


@pytest.mark.parametrize(("key", "path", "rng"), CASES, ids=[".".join(c[1]) for c in CASES])
def test_stated_ranges_are_enforced(key: str, path: tuple[str, ...], rng: StatedRange) -> None:
    integer = isinstance(rng.lo, int)
    for edge in (rng.lo, rng.hi):
        cfg = load_text(ActuatorConfig, _text(path, edge), source="cfg.yaml")
        obj: Any = cfg
        for part in path:
            obj = getattr(obj, part)
        assert obj == edge
    below, above = (rng.lo - 1, rng.hi + 1) if integer else (rng.lo * 0.99, rng.hi * 1.01)
    for outside in (below, above):
        with pytest.raises(ConfigError) as info:
            load_text(ActuatorConfig, _text(path, outside), source="cfg.yaml")
        err = info.value
        # the line of the key itself, the section as the key, the range and the value
        assert err.line == len(path) + 1 and err.key == ".".join(path[:-1])
        assert f"{path[-1]} must be in {rng.lo:g}..{rng.hi:g}" in str(err)
        assert repr(outside) in str(err) or repr(float(outside)) in str(err)


def test_the_issue_case_max_speed() -> None:
    with pytest.raises(ConfigError) as info:
        load_text(ActuatorConfig, "seed: 2\ncontroller:\n  period: 0.01\n  max_speed_rpm: 99999\n",
                  source="a.yaml")
    assert str(info.value).startswith("a.yaml:4: controller: max_speed_rpm must be in "
                                      "100..3000 rpm (got 99999.0;")


def _number(text: str) -> float:
    try:
        return int(text, 0)
    except ValueError:
        return float(text)


def test_the_ranges_are_those_of_the_eds() -> None:
    """Each live setting's configuration range is its object's LowLimit..HighLimit (scaled):
    a configuration the node accepts never gives an object a default its SDO would refuse."""
    eds = configparser.ConfigParser()
    eds.read(eds_path(), encoding="utf-8")
    assert len(SETTINGS) == sum(1 for k in STATED_RANGES if not k.startswith("sensors."))
    for setting in SETTINGS:
        # read as text: canopen's EDS import drops the limits of REAL32 objects
        sec = eds[f"{setting.obj.index:04X}sub{setting.obj.subindex}"]
        low, high = (_number(sec[k]) for k in ("LowLimit", "HighLimit"))
        rng = STATED_RANGES[f"{setting.section}.{setting.key}"]
        assert (rng.lo, rng.hi) == pytest.approx(
            (setting.to_config(low), setting.to_config(high)), rel=1e-6)
        default = getattr(getattr(ActuatorConfig(), setting.section), setting.key)
        assert rng.lo <= default <= rng.hi


@pytest.mark.parametrize("text", [
    "controller: {open_target_deg: 95}\n",  # beyond the stop at 91 deg
    "plant: {kinematics: {angle_min_deg: 2}}\n",  # the closed target 0 below the stop
])
def test_the_travel_lies_inside_the_mechanical_stops(text: str) -> None:
    with pytest.raises(ConfigError, match=r"cfg.yaml:1: controller: the travel 0\.\.9\d deg must "
                                          r"lie inside plant.kinematics' stops"):
        load_text(ActuatorConfig, text, source="cfg.yaml")
    assert load_text(ActuatorConfig, "controller: {open_target_deg: 91}\n").controller \
        .open_target_deg == 91.0
