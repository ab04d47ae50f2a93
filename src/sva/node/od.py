"""Object dictionary: the EDS loaded with :func:`canopen.import_od`, plus typed helpers.

canopen 2.4.1 parses ``LowLimit``/``HighLimit`` with ``int()``, so REAL32 limits such as
``0.05`` are silently dropped; :func:`load_object_dictionary` re-reads them from the EDS.
ARRAY objects in canopen answer any sub-index 1..255 (they are synthesised from sub 1);
:meth:`DeviceDictionary.entry` only accepts the sub-indices the EDS defines.

A process holding many nodes (:mod:`sva.node.field`) builds a dictionary per node from one
EDS: the file is parsed once per process (and again when it changes), and each node gets a
copy of that parse with its node-ID-relative values resolved, as a fresh import would give.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
import struct
from collections.abc import Iterator
from configparser import RawConfigParser
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, TypeVar

import canopen
from canopen.objectdictionary import (
    ODArray,
    ODRecord,
    ODVariable,
    datatypes,
)
from canopen.objectdictionary.eds import _convert_variable  # the import's own conversion

from sva.node.errors import AbortCode, ObjectDictionaryError, SdoAbort

logger = logging.getLogger(__name__)

#: A decoded object value.
Value = int | float | str | bytes
#: A numeric limit (LowLimit / HighLimit).
Limit = int | float

_T = TypeVar("_T")

_COMMISSIONING = re.compile(r"^\s*\[DeviceComissioning\]", re.MULTILINE)
_SUB_SECTION = re.compile(r"^([0-9A-Fa-f]{4})[Ss]ub([0-9A-Fa-f]+)$")
_TOP_SECTION = re.compile(r"^([0-9A-Fa-f]{4})$")


@dataclass(frozen=True)
class _Codec:
    """The fixed-size encoding of an entry, for the fast path of :meth:`Entry.encode` /
    :meth:`Entry.decode` (every TPDO payload and live value goes through them)."""

    packer: struct.Struct
    size: int
    integer: bool
    low: Limit | None  # canopen's own min / max: outside them its encoder logs a warning
    high: Limit | None


class Entry:
    """One sub-object (or a plain VAR object, sub-index 0) of the dictionary.

    Its type-derived attributes are computed once, here (an entry's variable does not change
    its type): they are read on every payload built and every value decoded. Plain attributes
    rather than ``functools.cached_property``, which the optional compiled build (mypyc) does
    not cache: there every read rebuilt the codec.
    """

    __slots__ = (
        "_codec",
        "bit_length",
        "data_type",
        "high",
        "index",
        "is_float",
        "is_numeric",
        "low",
        "size",
        "subindex",
        "var",
    )

    def __init__(self, index: int, subindex: int, var: ODVariable,
                 low: Limit | None = None, high: Limit | None = None) -> None:
        self.index = index
        self.subindex = subindex
        self.var = var
        self.low = low
        self.high = high
        data_type = self.data_type = int(var.data_type or 0)
        self.is_numeric: bool = data_type in datatypes.NUMBER_TYPES
        self.is_float: bool = data_type in datatypes.FLOAT_TYPES
        #: Size in bytes of a fixed-size type, ``None`` for strings and domains.
        self.size: int | None = len(var) // 8 if var.fixed_size else None
        self.bit_length: int = len(var)
        packer = ODVariable.STRUCT_TYPES.get(data_type)
        self._codec: _Codec | None = None
        if packer is not None and self.is_numeric:
            self._codec = _Codec(packer, packer.size, data_type in datatypes.INTEGER_TYPES,
                                 var.min, var.max)

    def __repr__(self) -> str:
        return f"Entry(0x{self.index:04X}, {self.subindex}, {self.name!r})"

    @property
    def name(self) -> str:
        return self.var.qualname

    @property
    def readable(self) -> bool:
        return self.var.readable

    @property
    def writable(self) -> bool:
        return self.var.writable

    @property
    def mappable(self) -> bool:
        return bool(self.var.pdo_mappable)

    def decode(self, data: bytes) -> Value:
        """Decode raw object data; raise :class:`SdoAbort` if the length is wrong."""
        codec = self._codec
        if codec is not None and len(data) == codec.size:  # a number: what canopen does
            number: int | float = codec.packer.unpack(data)[0]
            return number
        size = self.size
        if size is not None and len(data) != size:
            code = AbortCode.LENGTH_TOO_HIGH if len(data) > size else AbortCode.LENGTH_TOO_LOW
            raise SdoAbort(code, f"{len(data)} bytes for a {size}-byte object")
        try:
            value = self.var.decode_raw(bytes(data))
        except Exception as exc:  # canopen raises its own ObjectDictionaryError
            raise SdoAbort(AbortCode.TYPE_MISMATCH, str(exc)) from exc
        if isinstance(value, bytearray):
            value = bytes(value)
        return value

    def encode(self, value: Value) -> bytes:
        """Encode a value to raw object data; raise :class:`ObjectDictionaryError`."""
        codec = self._codec
        if codec is not None:  # a number in range: what canopen's encoder does, without it
            kind = type(value)
            if (kind is int or (kind is float and not codec.integer)) and (
                    (codec.low is None or value >= codec.low)  # type: ignore[operator]
                    and (codec.high is None or value <= codec.high)):  # type: ignore[operator]
                try:
                    return codec.packer.pack(value)
                except struct.error:  # the full path below says why
                    pass
        if isinstance(value, bool):
            value = int(value)
        if self.data_type in datatypes.INTEGER_TYPES and isinstance(value, float):
            if not value.is_integer():
                raise ObjectDictionaryError(f"{self.name}: {value!r} is not an integer")
            value = int(value)
        try:
            data = self.var.encode_raw(value)
        except Exception as exc:
            raise ObjectDictionaryError(f"{self.name}: cannot encode {value!r}: {exc}") from exc
        return bytes(data)

    def check_limits(self, value: Value) -> int | None:
        """Return the abort code if ``value`` is outside LowLimit/HighLimit or is not a finite
        number, else ``None``."""
        if not self.is_numeric or isinstance(value, (str, bytes)):
            return None
        if isinstance(value, float) and not math.isfinite(value):
            # NaN compares false with everything, so a NaN limit would silently switch its
            # range check off (a CiA 443 channel limit: the out-of-range status bit never
            # sets); +-inf is no measurement either. Refused on every REAL object, with or
            # without Low/HighLimit.
            return AbortCode.INVALID_VALUE
        if self.high is not None and value > self.high:
            return AbortCode.VALUE_TOO_HIGH
        if self.low is not None and value < self.low:
            return AbortCode.VALUE_TOO_LOW
        return None

    def default_bytes(self) -> bytes:
        """The power-on value: ParameterValue, else DefaultValue, else zero."""
        # read as Any, not as canopen annotates them (int | None): a string object's value
        # is a str (compiled code would check the annotation and refuse it)
        var: Any = self.var
        for candidate in (var.value, var.default):
            if candidate is not None:
                return self.encode(candidate)
        size = self.size
        return bytes(size) if size is not None else b""


class DeviceDictionary:
    """The object dictionary of one device (a node-ID resolved EDS)."""

    def __init__(
        self,
        od: canopen.ObjectDictionary,
        limits: dict[tuple[int, int], tuple[Limit | None, Limit | None]] | None = None,
    ) -> None:
        self.od = od
        self._entries: dict[tuple[int, int], Entry] = {}
        limits = limits or {}
        for var in _iter_od_variables(od):
            key = (var.index, var.subindex)
            low, high = limits.get(key, (var.min, var.max))
            self._entries[key] = Entry(var.index, var.subindex, var, low, high)

    def __contains__(self, key: object) -> bool:
        return key in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def has_index(self, index: int) -> bool:
        return index in self.od

    def entry(self, index: int, subindex: int = 0) -> Entry:
        """Look an entry up; raise :class:`SdoAbort` 0x06020000 / 0x06090011 if absent."""
        found = self._entries.get((index, subindex))
        if found is not None:
            return found
        if index not in self.od:
            raise SdoAbort(AbortCode.NO_OBJECT, f"0x{index:04X}")
        raise SdoAbort(AbortCode.NO_SUBINDEX, f"0x{index:04X}:{subindex:02X}")

    def entries(self) -> Iterator[Entry]:
        """All entries, sorted by (index, sub-index)."""
        for key in sorted(self._entries):
            yield self._entries[key]

    def entries_in(self, indices: range) -> Iterator[Entry]:
        for entry in self.entries():
            if entry.index in indices:
                yield entry


def _iter_od_variables(od: canopen.ObjectDictionary) -> Iterator[ODVariable]:
    for index in sorted(od.indices):
        obj = od.indices[index]
        if isinstance(obj, ODVariable):
            yield obj
        elif isinstance(obj, (ODRecord, ODArray)):
            for sub in sorted(obj.subindices):
                yield obj.subindices[sub]


def _parse_limit(text: str, data_type: int) -> Limit | None:
    text = text.strip()
    if not text or "$NODEID" in text.upper():
        return None
    try:
        if data_type in datatypes.FLOAT_TYPES:
            return float(text)
        number = int(text, 0)
    except ValueError:
        logger.warning("Ignoring unparsable limit %r", text)
        return None
    if data_type in datatypes.SIGNED_TYPES:
        bits = ODVariable.STRUCT_TYPES[data_type].size * 8
        if number >= 1 << (bits - 1):
            number -= 1 << bits
    return number


_Limits = dict[tuple[int, int], tuple[Limit | None, Limit | None]]


def _read_limits(path: Path) -> _Limits:
    """The EDS's Low/HighLimit, read once per file version and process: a second
    configparser pass of the whole EDS per node would cost as much as canopen's import
    (a node set builds many dictionaries from one EDS). Keyed by the file's modification
    time and size, so an EDS edited between two loads is read again. The table is shared:
    :class:`DeviceDictionary` only reads it."""
    stat = path.stat()
    return _read_limits_of(str(path.resolve()), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _read_limits_of(path: str, _mtime_ns: int, _size: int) -> _Limits:
    eds = RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str  # type: ignore[assignment,method-assign]
    with open(path, encoding="ascii", errors="replace") as fp:
        eds.read_file(fp)
    limits: _Limits = {}
    for section in eds.sections():
        match = _SUB_SECTION.match(section)
        if match:
            key = (int(match.group(1), 16), int(match.group(2), 16))
        elif _TOP_SECTION.match(section):
            key = (int(section, 16), 0)
        else:
            continue
        if not (eds.has_option(section, "LowLimit") or eds.has_option(section, "HighLimit")):
            continue
        data_type = int(eds.get(section, "DataType", fallback="0"), 0)
        low = _parse_limit(eds.get(section, "LowLimit", fallback=""), data_type)
        high = _parse_limit(eds.get(section, "HighLimit", fallback=""), data_type)
        limits[key] = (low, high)
    return limits


def load_object_dictionary(
    eds_path: str | PathLike[str], node_id: int | None = None
) -> DeviceDictionary:
    """Load an EDS with :func:`canopen.import_od`, resolving ``$NODEID`` with ``node_id``.

    canopen parses the file once per file version and process (:func:`_template_of`); each
    call gets a dictionary of its own, copied from that parse (:func:`_copy_od`), with its
    node-ID-relative values (``$NODEID`` in a DefaultValue or ParameterValue) resolved for
    ``node_id`` by canopen's own conversion: the same dictionary a fresh ``import_od`` of
    the file gives, for about a tenth of its time.
    """
    path = Path(eds_path)
    if not path.is_file():
        raise ObjectDictionaryError(f"EDS not found: {path}")
    try:
        stat = path.stat()
        template, relative, commissioning = _template_of(
            str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    except Exception as exc:
        raise ObjectDictionaryError(f"cannot import {path}: {exc}") from exc
    od = _copy_od(template, relative, node_id, commissioning)
    dictionary = DeviceDictionary(od, _read_limits(path))
    logger.debug("Loaded %s: %d objects, %d entries", path, len(od), len(dictionary))
    return dictionary


@functools.lru_cache(maxsize=8)
def _template_of(path: str, _mtime_ns: int,
                 _size: int) -> tuple[canopen.ObjectDictionary, frozenset[int], bool]:
    """The EDS as canopen imports it without a node-ID (so its own DeviceComissioning NodeID,
    if any), and the ``id()`` of its variables whose values name ``$NODEID``. Never handed
    out: :func:`_copy_od` copies it. Keyed by modification time and size, so an EDS edited
    between two loads is parsed again."""
    od = canopen.import_od(path, None)
    relative = frozenset(id(var) for var in _iter_od_variables(od)
                         if any(_names_node_id(raw) for raw in _raw_values(var)))
    with open(path, encoding="ascii", errors="replace") as fp:
        commissioning = _COMMISSIONING.search(fp.read()) is not None
    return od, relative, commissioning


def _raw_values(var: ODVariable) -> tuple[str | None, str | None]:
    return var.__dict__.get("default_raw"), var.__dict__.get("value_raw")


def _names_node_id(raw: str | None) -> bool:
    # canopen's test, on the text as _convert_variable sees it (spaces out, upper case)
    return raw is not None and "$NODEID" in raw.replace(" ", "").upper()


def _clone(obj: _T) -> _T:
    """A copy of ``obj`` with copies of its dict / set / list attributes (value descriptions,
    bit definitions, ...): nothing mutable is shared between two nodes' dictionaries."""
    new = object.__new__(type(obj))
    attrs = dict(obj.__dict__)
    for key, value in attrs.items():
        if type(value) in (dict, set, list):
            attrs[key] = type(value)(value)
    new.__dict__ = attrs
    return new


def _copy_od(template: canopen.ObjectDictionary, relative: frozenset[int],
             node_id: int | None, commissioning: bool) -> canopen.ObjectDictionary:
    """A dictionary of its own from ``template``: every object and variable copied, the
    parent links pointing into the copy, the ``$NODEID`` values resolved for ``node_id``
    (and, with a DeviceComissioning section, ``od.node_id`` set to it, as canopen does)."""
    od = _clone(template)
    od.device_information = _clone(template.device_information)
    copies: dict[int, Any] = {}
    for obj in template.indices.values():
        new = _clone(obj)
        new.parent = od
        copies[id(obj)] = new
        if isinstance(obj, ODVariable):
            continue
        for var in obj.subindices.values():
            member = _clone(var)
            member.parent = new
            copies[id(var)] = member
        new.subindices = {sub: copies[id(var)] for sub, var in obj.subindices.items()}
        new.names = {name: copies[id(var)] for name, var in obj.names.items()}
    od.indices = {index: copies[id(obj)] for index, obj in template.indices.items()}
    od.names = {name: copies[id(obj)] for name, obj in template.names.items()}
    if node_id is not None:
        if commissioning:
            od.node_id = node_id
        for key in relative:
            _resolve_node_id(copies[key], node_id)
    return od


def _resolve_node_id(var: ODVariable, node_id: int) -> None:
    """``var``'s DefaultValue / ParameterValue as canopen's import with ``node_id`` sets them
    (a value it cannot convert stays unset, as there)."""
    default_raw, value_raw = _raw_values(var)
    for attr, raw in (("default", default_raw), ("value", value_raw)):
        if raw is None:
            continue
        try:
            setattr(var, attr, _convert_variable(node_id, var.data_type, raw))
        except ValueError:
            setattr(var, attr, None)


def default_eds_path() -> Path:
    """The project's EDS: ``$SVA_EDS`` if set, else the one shipped in :mod:`sva.profile`."""
    env = os.environ.get("SVA_EDS")
    if env:
        return Path(env)
    from sva.profile import eds_path  # the package data, wherever the package is installed

    return eds_path()
