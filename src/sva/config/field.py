"""Field files: the actuators one ``svanode`` runs on one bus (see docs/field.md).

::

    name: tree-1                     # free text
    defaults:                        # ActuatorConfig overrides for every node
      controller: {kp: 2.0}
    nodes:
      - node_id: 0x20
        tag: XV-101                  # the valve tag: logs, status lines
      - node_id: 0x21
        tag: XV-102
        serial: 0x1002               # 0x1018 sub 4 (default: the field's --serial + index)
        config: xv-102.yaml          # an actuator configuration file (relative to this one)
        actuator:                    # overrides on top of defaults and config, merged deeply
          plant: {pump: {eta_ref: 0.80}}
        start_off: true              # start unpowered (S1)
        faults:                      # sensor faults injected at start
          - {sensor: position, kind: BIAS, value: 2.0}

Every node's configuration is ``defaults``, then its ``config`` file, then its ``actuator``
mapping, each merged over the one before key by key. A node without an explicit ``seed``
(in ``actuator``) gets the seed of that configuration plus its index in the list, so that two
valves of one field do not share their sensor noise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml

from sva.config.loader import ConfigError, compose, load_file, load_node, read_file
from sva.config.schema import ActuatorConfig
from sva.profile import FaultKind

#: CANopen node-IDs a configured node may have.
NODE_IDS = range(1, 128)
#: The measurements a field file may fault at start (the world's names).
FieldSensor = Literal["position", "torque", "p_a", "p_b", "p_spring", "p_comp", "motor_speed"]


@dataclass(frozen=True, slots=True)
class FieldFault:
    """A sensor fault present from the start (as 0x2101 would inject it)."""

    sensor: FieldSensor
    kind: FaultKind
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.kind == FaultKind.NONE:
            raise ValueError("kind NONE injects nothing: leave the fault out")


@dataclass(frozen=True, slots=True)
class FieldNode:
    """One actuator of a field."""

    node_id: int
    tag: str = ""
    serial: int | None = None
    config: str | None = None
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    start_off: bool = False
    faults: tuple[FieldFault, ...] = ()

    def __post_init__(self) -> None:
        if self.node_id not in NODE_IDS:
            raise ValueError(f"node_id must be 1..127, not {self.node_id}")
        if self.serial is not None and not 0 <= self.serial <= 0xFFFFFFFF:
            raise ValueError(f"serial must be 0..0xFFFFFFFF, not {self.serial}")

    @property
    def name(self) -> str:
        """The tag, else the node-ID."""
        return self.tag or f"0x{self.node_id:02X}"


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """The actuators of one bus."""

    nodes: tuple[FieldNode, ...]
    name: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not self.nodes:
            raise ValueError("a field needs at least one node")
        seen: dict[str, set[object]] = {"node_id": set(), "serial": set(), "tag": set()}
        for node in self.nodes:
            for key in seen:
                value = getattr(node, key)
                if value in (None, ""):
                    continue
                if value in seen[key]:
                    shown = f"0x{value:X}" if isinstance(value, int) else repr(value)
                    raise ValueError(f"two nodes have {key} {shown}")
                seen[key].add(value)


def node_range(first: int, last: int, config: ActuatorConfig | None = None) -> FieldSpec:
    """A field of the node-IDs ``first..last``, each with ``config`` (seed plus index)."""
    base = config or ActuatorConfig()
    if not (first in NODE_IDS and last in NODE_IDS and first <= last):
        raise ValueError(f"a node-ID range is first..last within 1..127, not "
                         f"0x{first:02X}-0x{last:02X}")
    return FieldSpec(tuple(
        FieldNode(node_id, actuator=dataclasses.replace(base, seed=base.seed + i))
        for i, node_id in enumerate(range(first, last + 1))))


def load_field(path: str | Path, base: ActuatorConfig | None = None) -> FieldSpec:
    """Load and check a field file; ``base`` is the configuration ``defaults`` merge over.

    :raises ConfigError: naming the file, line and key of what is wrong.
    """
    p = Path(path)
    source = str(p)
    root = compose(read_file(p), source)
    if not isinstance(root, yaml.MappingNode):
        raise ConfigError("a field file is a mapping with a 'nodes' list", source=source)
    defaults = _take(root, "defaults", source)
    nodes = next((v for k, v in root.value if k.value == "nodes"), None)
    actuators = ([_take(item, "actuator", source) for item in nodes.value]
                 if isinstance(nodes, yaml.SequenceNode) else [])
    spec = load_node(FieldSpec, root, source=source)
    common = base or ActuatorConfig()
    if defaults is not None:
        common = load_node(ActuatorConfig, defaults, source=source, key="defaults", base=common)
    resolved = []
    for i, (node, overrides) in enumerate(zip(spec.nodes, actuators, strict=True)):
        cfg = common
        if node.config is not None:
            cfg = load_file(ActuatorConfig, p.parent / node.config, base=cfg)
        seeded = overrides is not None and _has_key(overrides, "seed")
        if overrides is not None:
            cfg = load_node(ActuatorConfig, overrides, source=source,
                            key=f"nodes[{i}].actuator", base=cfg)
        if not seeded:
            cfg = dataclasses.replace(cfg, seed=cfg.seed + i)
        resolved.append(dataclasses.replace(node, actuator=cfg))
    return dataclasses.replace(spec, nodes=tuple(resolved))


def _take(mapping: yaml.Node, key: str, source: str) -> yaml.MappingNode | None:
    """Remove ``key`` from a YAML mapping node and return its value (a mapping), if any."""
    if not isinstance(mapping, yaml.MappingNode):
        return None
    for i, (k, v) in enumerate(mapping.value):
        if isinstance(k, yaml.ScalarNode) and k.value == key:
            if not isinstance(v, yaml.MappingNode):
                raise ConfigError("expected a mapping of actuator settings", source=source,
                                  line=v.start_mark.line + 1, key=key)
            del mapping.value[i]
            return v
    return None


def _has_key(mapping: yaml.MappingNode, key: str) -> bool:
    return any(isinstance(k, yaml.ScalarNode) and k.value == key for k, _ in mapping.value)
