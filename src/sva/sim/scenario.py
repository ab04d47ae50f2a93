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
    faults:                    # timed sensor faults
      - {t: 200.0, sensor: position, kind: ZERO_VOLT, value: 0.0, until: null}
    trace_period: 0.1          # s between samples kept for the plot
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from sva.config.loader import ConfigError, load_file, load_text
from sva.config.schema import ActuatorConfig
from sva.profile import Command, FaultKind

BUILTIN = ("paper-1", "paper-2", "healthy-1h")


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
    t: float
    sensor: Literal["position", "torque"]
    kind: FaultKind
    value: float = 0.0
    until: float | None = None  # s, fault cleared at this time (None: permanent)

    def __post_init__(self) -> None:
        if self.t < 0.0:
            raise ValueError("t must be >= 0")
        if self.kind == FaultKind.NONE:
            raise ValueError("kind NONE is not a fault")
        if self.until is not None and self.until <= self.t:
            raise ValueError("until must be after t")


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
    trace_period: float = 0.1

    def __post_init__(self) -> None:
        if not self.duration > 0.0:
            raise ValueError("duration must be > 0")
        if not self.trace_period > 0.0:
            raise ValueError("trace_period must be > 0")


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
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read: {exc.strerror}", source=str(path)) from None
        source = str(path)
    else:
        raise ConfigError(f"no such file, and not a built-in scenario ({', '.join(BUILTIN)})",
                          source=str(spec))
    scenario = load_text(Scenario, text, source=source)
    if base is not None:
        # Re-apply the scenario's overrides on top of the --config file.
        scenario = _rebase(scenario, text, source, base)
    return scenario


def _rebase(scenario: Scenario, text: str, source: str, base: ActuatorConfig) -> Scenario:
    import dataclasses

    import yaml

    from sva.config.loader import compose, load_node

    root = compose(text, source)
    actuator = base
    if isinstance(root, yaml.MappingNode):
        for k, v in root.value:
            if k.value == "actuator":
                actuator = load_node(ActuatorConfig, v, source=source, key="actuator", base=base)
    return dataclasses.replace(scenario, actuator=actuator)


def load_config(path: str | Path) -> ActuatorConfig:
    """Load an actuator configuration file (plant, sensors, controller, twin, ...)."""
    return load_file(ActuatorConfig, path)
