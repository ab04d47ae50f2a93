"""Load YAML into frozen, validated dataclasses, with errors that name the key and the line.

The loader walks PyYAML's node tree (not the plain data) so that every value keeps its source
mark; dataclass fields are built recursively from their type hints.  Each dataclass may define
``validate()`` raising :class:`ValueError`; the message is re-raised as a :class:`ConfigError`
pointing at the mapping that produced the object.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or override is malformed; the message names the key and the line."""

    def __init__(self, message: str, *, source: str = "<config>", line: int | None = None,
                 key: str = "") -> None:
        self.source = source
        self.line = line
        self.key = key
        where = source if line is None else f"{source}:{line}"
        super().__init__(f"{where}: {key + ': ' if key else ''}{message}")


def _line(node: yaml.Node | None) -> int | None:
    return None if node is None else node.start_mark.line + 1


def _plain(node: yaml.Node) -> Any:
    loader = yaml.SafeLoader("")
    try:
        return loader.construct_object(node, deep=True)
    finally:
        loader.dispose()


class _Ctx:
    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, msg: str, node: yaml.Node | None, key: str) -> ConfigError:
        return ConfigError(msg, source=self.source, line=_line(node), key=key)


def _convert(tp: Any, node: yaml.Node, key: str, ctx: _Ctx) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if isinstance(node, yaml.ScalarNode) and _plain(node) is None:
            if type(None) in get_args(tp):
                return None
            raise ctx.error("a value is required", node, key)
        return _convert(args[0], node, key, ctx)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(node, yaml.MappingNode):
            raise ctx.error(f"expected a mapping for {tp.__name__}", node, key)
        return _build(tp, node, key, ctx)
    if origin is tuple:
        if not isinstance(node, yaml.SequenceNode):
            raise ctx.error("expected a list", node, key)
        targs = get_args(tp)
        if len(targs) == 2 and targs[1] is Ellipsis:
            return tuple(_convert(targs[0], n, f"{key}[{i}]", ctx)
                         for i, n in enumerate(node.value))
        if len(targs) != len(node.value):
            raise ctx.error(f"expected a list of {len(targs)} items", node, key)
        return tuple(_convert(a, n, f"{key}[{i}]", ctx) for i, (a, n) in
                     enumerate(zip(targs, node.value, strict=True)))
    if origin is typing.Literal:
        value = _plain(node)
        if value not in get_args(tp):
            choices = ", ".join(repr(a) for a in get_args(tp))
            raise ctx.error(f"{value!r} is not one of {choices}", node, key)
        return value
    if not isinstance(node, yaml.ScalarNode):
        raise ctx.error(f"expected a {getattr(tp, '__name__', tp)} value", node, key)
    value = _plain(node)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ctx.error(f"expected a number, got {value!r}", node, key)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ctx.error(f"expected an integer, got {value!r}", node, key)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ctx.error(f"expected true or false, got {value!r}", node, key)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ctx.error(f"expected a string, got {value!r}", node, key)
        return value
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return tp[value] if isinstance(value, str) and value in tp.__members__ else tp(value)
        except (ValueError, KeyError):
            raise ctx.error(f"{value!r} is not a valid {tp.__name__}", node, key) from None
    raise ctx.error(f"unsupported field type {tp!r}", node, key)  # pragma: no cover


def _build(cls: type[T], node: yaml.MappingNode, prefix: str, ctx: _Ctx,
           base: T | None = None) -> T:
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for knode, vnode in node.value:
        name = _plain(knode)
        key = f"{prefix}.{name}" if prefix else str(name)
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise ctx.error(f"unknown key (expected one of: {known})", knode, key)
        if name in kwargs:
            raise ctx.error("duplicate key", knode, key)
        sub_base = getattr(base, name) if base is not None else _default(fields[name])
        tp = hints[name]
        if (sub_base is not None and dataclasses.is_dataclass(sub_base)
                and isinstance(vnode, yaml.MappingNode)):
            kwargs[name] = _build(type(sub_base), vnode, key, ctx, sub_base)
        else:
            kwargs[name] = _convert(tp, vnode, key, ctx)
    try:
        if base is not None:
            obj = dataclasses.replace(base, **kwargs)  # type: ignore[type-var]
        else:
            obj = cls(**kwargs)
    except TypeError as exc:  # missing required fields
        raise ctx.error(str(exc), node, prefix) from None
    except ValueError as exc:
        raise ctx.error(str(exc), _named_key(node, str(exc)), prefix) from None
    return obj


def _default(f: dataclasses.Field[Any]) -> Any:
    """The field's default when it is a dataclass instance, else None.

    A partial mapping for such a field is merged into its default, key by key, at every level
    (``sensors: {position: {noise_std: 0.05}}`` is the default position sensor with one value
    changed); the field's class defaults alone would lose the values its factory sets (the
    position sensor's range has no class default at all).
    """
    if f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    elif f.default is not dataclasses.MISSING:
        value = f.default
    else:
        return None
    return value if dataclasses.is_dataclass(value) else None


_LEADING_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _named_key(node: yaml.MappingNode, message: str) -> yaml.Node:
    """The key node of the field a validation message begins with (``max_speed_rpm must be
    in 100..3000``, ``failsafe.spring_area * ...``), so that the error has that key's line;
    the mapping itself when the message names none of its keys."""
    match = _LEADING_NAME.match(message)
    if match is not None:
        for knode, _ in node.value:
            if isinstance(knode, yaml.ScalarNode) and knode.value == match.group():
                return knode
    return node


def load_node(cls: type[T], node: yaml.Node, *, source: str = "<config>", key: str = "",
              base: T | None = None) -> T:
    """Build ``cls`` from an already composed YAML node (used for nested documents)."""
    ctx = _Ctx(source)
    if not isinstance(node, yaml.MappingNode):
        raise ctx.error(f"expected a mapping for {cls.__name__}", node, key)
    return _build(cls, node, key, ctx, base)


def compose(text: str, source: str) -> yaml.Node | None:
    """Parse YAML text into a node tree, turning syntax errors into :class:`ConfigError`."""
    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        line = None if mark is None else mark.line + 1
        raise ConfigError(f"YAML syntax error: {exc.problem}", source=source, line=line) from None


def load_text(cls: type[T], text: str, *, source: str = "<string>", base: T | None = None) -> T:
    """Load ``cls`` from YAML text; keys absent from the text keep ``base``'s (or the defaults)."""
    node = compose(text, source)
    if node is None:
        return base if base is not None else cls()
    return load_node(cls, node, source=source, base=base)


def read_file(path: str | Path) -> str:
    """The text of a configuration file (UTF-8); a file that cannot be read is a
    :class:`ConfigError` naming it and why (the OS's words, without its traceback)."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", source=str(p)) from None


def load_file(cls: type[T], path: str | Path, *, base: T | None = None) -> T:
    """Load ``cls`` from a YAML file; see :func:`load_text`."""
    p = Path(path)
    return load_text(cls, read_file(p), source=str(p), base=base)


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain dicts/lists (for reports and ``--dump-config``)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj
