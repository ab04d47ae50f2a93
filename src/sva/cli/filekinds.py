"""The kinds of YAML file the tools read, told apart by their top-level keys.

``svasim validate FILE`` checks a file as the kind it looks like (``--kind`` to say which);
a file checked as one kind that looks like another gets that said, with the tool that reads
it, instead of the first key the expected kind does not know (an actuator configuration
checked as a scenario used to say ``controller: unknown key``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from sva.config.loader import ConfigError, compose, read_file
from sva.config.schema import ActuatorConfig
from sva.sim.scenario import Scenario, load_config, load_scenario
from sva.sim.sweep import SWEEP_KEYS, load_sweep


@dataclass(frozen=True, slots=True)
class FileKind:
    name: str  # the --kind value
    label: str  # "an actuator configuration"
    keys: frozenset[str]  # every top-level key it may have
    readers: str  # the commands that read it

    @property
    def noun(self) -> str:
        """The label without its article ("actuator configuration")."""
        return self.label.split(" ", 1)[1]


KINDS: dict[str, FileKind] = {k.name: k for k in (
    FileKind("scenario", "a scenario",
             frozenset(f.name for f in dataclasses.fields(Scenario)), "svasim run FILE"),
    FileKind("actuator", "an actuator configuration",
             frozenset(f.name for f in dataclasses.fields(ActuatorConfig)),
             "svasim run SCENARIO --config FILE, svanode --config FILE"),
    FileKind("sweep", "a sweep", frozenset(SWEEP_KEYS), "svasim sweep FILE"),
)}


def _top_keys(node: yaml.Node | None) -> list[str]:
    if not isinstance(node, yaml.MappingNode):
        return []
    return [k.value for k, _ in node.value if isinstance(k, yaml.ScalarNode)]


def detect_kind(text: str, source: str = "<string>") -> FileKind | None:
    """The kind whose own keys (those no other kind has) the file uses most; among equals, one
    that knows every top-level key of the file. None: the file has none of any kind's own keys
    (or is not a mapping). A misspelt key still leaves the kind its other keys show."""
    keys = set(_top_keys(compose(text, source)))
    best: tuple[int, bool, FileKind] | None = None
    for kind in KINDS.values():
        others = set().union(*(k.keys for k in KINDS.values() if k is not kind))
        own, fits = len(keys & kind.keys - others), keys <= kind.keys
        if own and (best is None or (own, fits) > best[:2]):
            best = (own, fits, kind)
    return None if best is None else best[2]


def _load(kind: FileKind, path: Path) -> None:
    if kind.name == "scenario":
        load_scenario(path)
    elif kind.name == "actuator":
        load_config(path)
    else:
        load_sweep(path)


def validate_file(path: str | Path, kind: str | None = None) -> FileKind:
    """Check ``path`` as ``kind`` (None: the kind it looks like, else a scenario); the kind
    it was checked as. A file that fails as ``kind`` and looks like another kind is refused
    with that said and the tools that read it."""
    p = Path(path)
    text = read_file(p)
    looks = detect_kind(text, str(p))
    expected = KINDS[kind] if kind is not None else (looks or KINDS["scenario"])
    try:
        _load(expected, p)
    except ConfigError as exc:
        if looks is None or looks is expected:
            raise
        raise ConfigError(
            f"this looks like {looks.label}; --kind {expected.name} expects {expected.label} "
            f"(use --kind {looks.name}, or {looks.readers}); as {expected.label}: "
            f"{exc}", source=str(p)) from None
    return expected
