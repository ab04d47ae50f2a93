"""Scenario files for ``svasim``: duration, configuration overrides, commands, cycles, faults.

Schema (YAML; every key optional except ``duration``; see docs/scenarios.md)::

    name: paper-1
    description: free text
    duration: 250.0            # s of simulated time
    actuator:                  # overrides of ActuatorConfig (plant, sensors, controller, twin,
      plant:                   #   estimator, detector, seed, start_preloaded)
        load: {seat_factor: 0.0}
    cycle:                     # open / dwell / close / dwell, repeated
      start: 2.0               # s, first OPEN
      open_dwell: 20.0         # s at open after the stroke ends
      close_dwell: 20.0        # s at closed after the stroke ends
      count: 4                 # 0 = until the end of the run
    commands:                  # timed commands (in addition to, or instead of, a cycle)
      - {t: 5.0, command: GOTO, target: 45.0}
    faults:                    # sensor faults, at a time or relative to the cycle
      - {t: 200.0, sensor: position, kind: ZERO_VOLT, value: 0.0, until: null}
      - {at: {cycle: 3, phase: mid-open}, sensor: p_a, kind: BIAS, value: 5, duration: 10}
    plant_changes:             # plant parameters that change during the run
      - {param: pump.eta_ref, from: 0.877, to: 0.80, t_start: 10, t_end: 900, kind: ramp}
      - {param: pump.eta_ref, to: 0.75, at: {cycle: 5, phase: rest-open}, kind: step}
    plant_faults:              # faults of the plant itself
      - {kind: JAM, value: 3000, ramp: 2, at: {cycle: 2, phase: mid-close}}
      - {kind: BROKEN_COUPLING, t: 100, duration: 20}
    plant_update_period: 0.1   # s between updates of a ramp (steps apply at their time)
    trace_period: 0.1          # s between samples kept for the plot
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml

from sva.config.loader import ConfigError, compose, load_file, load_node, read_file
from sva.config.schema import ActuatorConfig, PlantParams
from sva.profile import Command, FaultKind
from sva.world import MUTABLE_SECTIONS

BUILTIN = ("paper-1", "paper-2", "healthy-1h",
           # issue 11: the faults real sensors have, and a plant that changes
           "drift-rest", "drift-motion", "bias-step", "noise-burst", "torque-stuck",
           "pump-wear", "sudden-leak")

#: Points of a cycle a time can be given relative to. ``start-*``: the command; ``mid-*``: the
#: valve (truly) passing mid-travel; ``end-*``: the end of the stroke; ``rest-*``: halfway
#: through the dwell that follows (the valve at rest, well away from both strokes).
Phase = Literal["start-open", "mid-open", "end-open", "rest-open",
                "start-close", "mid-close", "end-close", "rest-close"]
PHASES: tuple[str, ...] = Phase.__args__  # type: ignore[attr-defined]

#: Every measurement a scenario can fault (the world's names; the bus has only the first two).
SensorName = Literal["position", "torque", "p_a", "p_b", "p_spring", "p_comp", "motor_speed"]


@dataclass(frozen=True, slots=True)
class RelTime:
    """A time relative to the run's cycle: ``offset`` s after ``phase`` of cycle ``cycle``."""

    cycle: int
    phase: Phase = "start-open"
    offset: float = 0.0

    def __post_init__(self) -> None:
        if self.cycle < 1:
            raise ValueError("cycle must be >= 1 (the first cycle is 1)")


#: When something happens: an absolute time (s) or a time relative to the cycle.
Timing = float | RelTime


def _check_window(obj: Any, start: str = "t") -> None:
    """One start (``t`` or ``at``) and at most one end (``until``, ``duration``, ``until_at``)."""
    t, at = getattr(obj, start), obj.at
    if (t is None) == (at is None):
        raise ValueError(f"give one of {start} or at")
    if t is not None and t < 0.0:
        raise ValueError(f"{start} must be >= 0")
    ends = [n for n in ("until", "duration", "until_at") if getattr(obj, n) is not None]
    if len(ends) > 1:
        raise ValueError(f"give at most one of until, duration, until_at (got {', '.join(ends)})")
    if obj.until is not None and t is not None and obj.until <= t:
        raise ValueError("until must be after t")
    if obj.duration is not None and not obj.duration > 0.0:
        raise ValueError("duration must be > 0")


@dataclass(frozen=True, slots=True)
class TimedCommand:
    t: float
    command: Command
    target: float | None = None

    def __post_init__(self) -> None:
        if self.t < 0.0:
            raise ValueError("t must be >= 0")
        if self.command == Command.GOTO and self.target is None:
            raise ValueError("GOTO needs a target")


@dataclass(frozen=True, slots=True)
class TimedFault:
    """A sensor fault from ``t`` (or ``at``) until ``until`` / ``duration`` / ``until_at``."""

    sensor: SensorName
    kind: FaultKind
    value: float = 0.0
    t: float | None = None
    at: RelTime | None = None
    until: float | None = None  # s, fault cleared at this time (None: permanent)
    duration: float | None = None  # s after the injection
    until_at: RelTime | None = None
    # A failure is a fault the detectors should flag; a detection during a fault that is not
    # (a noise burst, by default) counts as a false alarm. None: every kind but NOISE_BURST.
    failure: bool | None = None

    def __post_init__(self) -> None:
        _check_window(self)
        if self.kind == FaultKind.NONE:
            raise ValueError("kind NONE is not a fault")

    @property
    def start(self) -> Timing:
        return self.t if self.t is not None else self.at  # type: ignore[return-value]

    @property
    def is_failure(self) -> bool:
        return self.kind != FaultKind.NOISE_BURST if self.failure is None else self.failure


@dataclass(frozen=True, slots=True)
class PlantChange:
    """A plant parameter (``section.field`` of PlantParams) ramping or stepping to ``to``.

    The YAML key ``from`` is ``from_`` here (a Python keyword); ``from`` unset: the value the
    parameter has when the change begins.
    """

    param: str
    to: float
    kind: Literal["ramp", "step"] = "ramp"
    from_: float | None = None
    t: float | None = None  # step: its time
    t_start: float | None = None  # ramp: begins
    t_end: float | None = None  # ramp: ends (or give duration)
    at: RelTime | None = None  # instead of t / t_start
    duration: float | None = None  # ramp length

    def __post_init__(self) -> None:
        section, _, name = self.param.partition(".")
        if section not in MUTABLE_SECTIONS:
            raise ValueError(f"param {self.param!r}: only {', '.join(MUTABLE_SECTIONS)} "
                             "parameters can change during a run (the others define what the "
                             "plant state means)")
        fields = {f.name: f for f in dataclasses.fields(getattr(PlantParams(), section))}
        if name not in fields or "float" not in str(fields[name].type):
            numbers = ", ".join(f"{section}.{n}" for n, f in fields.items()
                                if "float" in str(f.type))
            raise ValueError(f"param {self.param!r} is not a number parameter (one of {numbers})")
        if self.kind == "step":
            if self.t_start is not None or self.t_end is not None or self.duration is not None:
                raise ValueError("a step has t (or at), no t_start, t_end or duration")
            if (self.t is None) == (self.at is None):
                raise ValueError("give one of t or at")
            return
        if self.t is not None:
            raise ValueError("a ramp has t_start (or at), not t")
        if (self.t_start is None) == (self.at is None):
            raise ValueError("give one of t_start or at")
        if (self.t_end is None) == (self.duration is None):
            raise ValueError("give one of t_end or duration")
        if self.at is not None and self.t_end is not None:
            raise ValueError("a ramp that starts at a relative time needs duration, not t_end")
        if self.t_start is not None and self.t_start < 0.0:
            raise ValueError("t_start must be >= 0")
        if self.t_end is not None and self.t_start is not None and self.t_end <= self.t_start:
            raise ValueError("t_end must be after t_start")
        if self.duration is not None and not self.duration > 0.0:
            raise ValueError("duration must be > 0")

    @property
    def start(self) -> Timing:
        if self.at is not None:
            return self.at
        return self.t if self.kind == "step" else self.t_start  # type: ignore[return-value]

    def length(self, t0: float) -> float:
        """The ramp's duration once it has begun at ``t0`` (0 for a step)."""
        if self.kind == "step":
            return 0.0
        return self.duration if self.duration is not None else (self.t_end or 0.0) - t0


@dataclass(frozen=True, slots=True)
class PlantFault:
    """A fault of the plant: a jammed valve or a broken motor-pump coupling.

    JAM: the valve's running friction rises to ``value`` N m over ``ramp`` s (0: at once);
    cleared, it steps back to what it was. BROKEN_COUPLING: the motor turns, the pump does not.
    """

    kind: Literal["JAM", "BROKEN_COUPLING"]
    value: float = 0.0
    ramp: float = 0.0
    t: float | None = None
    at: RelTime | None = None
    until: float | None = None
    duration: float | None = None
    until_at: RelTime | None = None

    def __post_init__(self) -> None:
        _check_window(self)
        if self.ramp < 0.0:
            raise ValueError("ramp must be >= 0")
        if self.kind == "JAM" and not self.value > 0.0:
            raise ValueError("a JAM needs value: the friction it rises to, N m (> 0)")

    @property
    def start(self) -> Timing:
        return self.t if self.t is not None else self.at  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class CycleSpec:
    start: float = 2.0
    open_dwell: float = 20.0
    close_dwell: float = 20.0
    count: int = 0

    def __post_init__(self) -> None:
        if self.start < 0.0 or self.open_dwell < 0.0 or self.close_dwell < 0.0:
            raise ValueError("start and dwells must be >= 0")
        if self.count < 0:
            raise ValueError("count must be >= 0")


@dataclass(frozen=True, slots=True)
class Scenario:
    duration: float
    name: str = "scenario"
    description: str = ""
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    cycle: CycleSpec | None = None
    commands: tuple[TimedCommand, ...] = ()
    faults: tuple[TimedFault, ...] = ()
    plant_changes: tuple[PlantChange, ...] = ()
    plant_faults: tuple[PlantFault, ...] = ()
    plant_update_period: float = 0.1  # s between ramp updates (~15 us each: 0.2 % at 0.1 s)
    trace_period: float = 0.1

    def __post_init__(self) -> None:
        if not self.duration > 0.0:
            raise ValueError("duration must be > 0")
        if not self.trace_period > 0.0:
            raise ValueError("trace_period must be > 0")
        if not self.plant_update_period > 0.0:
            raise ValueError("plant_update_period must be > 0")


def load_scenario(spec: str | Path, base: ActuatorConfig | None = None) -> Scenario:
    """Load a scenario from a file path or a built-in name (``paper-1``, ``paper-2``, ...).

    ``base`` (from ``--config``) is the configuration the scenario's ``actuator`` overrides.
    """
    path = Path(spec)
    if not path.exists() and str(spec) in BUILTIN:
        ref = resources.files("sva") / "data" / "scenarios" / f"{spec}.yaml"
        text = ref.read_text(encoding="utf-8")
        source = f"<builtin {spec}>"
    elif path.exists():
        text = read_file(path)
        source = str(path)
    else:
        raise ConfigError(f"no such file, and not a built-in scenario ({', '.join(BUILTIN)})",
                          source=str(spec))
    return scenario_from_text(text, source, base)


def scenario_from_text(text: str, source: str = "<string>",
                       base: ActuatorConfig | None = None) -> Scenario:
    """Validate scenario YAML ``text``; errors name ``source``, the key and the line."""
    root = compose(text, source)
    if root is None:
        raise ConfigError("empty scenario (duration is required)", source=source)
    _rename_keys(root, "plant_changes", {"from": "from_"})
    try:
        scenario = load_node(Scenario, root, source=source)
        if base is not None:
            # Re-apply the scenario's overrides on top of the --config file.
            actuator = base
            node = _find(root, "actuator")
            if node is not None:
                actuator = load_node(ActuatorConfig, node, source=source, key="actuator",
                                     base=base)
            scenario = dataclasses.replace(scenario, actuator=actuator)
        _check(scenario, root, source)
    except ConfigError as exc:
        exc.args = (str(exc).replace("from_", "from"),)  # the YAML key, not the field
        raise
    return scenario


def _rename_keys(root: yaml.Node, section: str, names: dict[str, str]) -> None:
    """Rename keys of the mappings listed under ``section`` (YAML keys that are Python
    keywords), keeping their marks for the error messages."""
    seq = _find(root, section)
    if not isinstance(seq, yaml.SequenceNode):
        return
    for item in seq.value:
        if isinstance(item, yaml.MappingNode):
            for k, _ in item.value:
                if isinstance(k, yaml.ScalarNode) and k.value in names:
                    k.value = names[k.value]


def _find(node: yaml.Node | None, *path: str | int) -> yaml.Node | None:
    """The node at ``path`` (mapping keys and list indices) under ``node``, or None."""
    for part in path:
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            node = next((v for k, v in node.value if k.value == part), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            node = node.value[part] if part < len(node.value) else None
        else:
            return None
    return node


def _check(sc: Scenario, root: yaml.Node, source: str) -> None:
    """What one entry cannot check alone: relative times need a cycle; the plant's values."""
    def error(msg: str, *path: str | int) -> ConfigError:
        node = _find(root, *path) or _find(root, *path[:-1])
        line = None if node is None else node.start_mark.line + 1
        key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path).lstrip(".")
        return ConfigError(msg, source=source, line=line, key=key)

    if sc.cycle is None:
        for section in ("faults", "plant_changes", "plant_faults"):
            for i, item in enumerate(getattr(sc, section)):
                for name in ("at", "until_at"):
                    if getattr(item, name, None) is not None:
                        raise error("a time relative to the cycle needs a cycle", section, i,
                                    name)
    plant = sc.actuator.plant
    for i, ch in enumerate(sc.plant_changes):
        section, _, name = ch.param.partition(".")
        if ch.from_ is None and getattr(getattr(plant, section), name) is None:
            raise error(f"{ch.param} is unset in this plant: give from", "plant_changes", i,
                        "param")
        for key, value in (("from_", ch.from_), ("to", ch.to)):
            if value is None:
                continue
            try:
                set_param(plant, ch.param, value)
            except ValueError as exc:
                raise error(str(exc), "plant_changes", i, key) from None


def set_param(plant: PlantParams, param: str, value: Any) -> PlantParams:
    """``plant`` with ``section.field`` set to ``value`` (validated by the dataclasses)."""
    section, _, name = param.partition(".")
    part = dataclasses.replace(getattr(plant, section), **{name: value})
    return dataclasses.replace(plant, **{section: part})


def get_param(plant: PlantParams, param: str) -> Any:
    section, _, name = param.partition(".")
    return getattr(getattr(plant, section), name)


def load_config(path: str | Path) -> ActuatorConfig:
    """Load an actuator configuration file (plant, sensors, controller, twin, ...)."""
    return load_file(ActuatorConfig, path)
