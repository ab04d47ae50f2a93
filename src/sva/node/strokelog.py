"""The stroke log: the node's record of the last strokes, served as DOMAIN object 0x2600.

The firmware tells its stroke listeners when a stroke starts and ends
(:class:`~sva.firmware.StrokeSummary`); the node keeps the last :data:`CAPACITY` of them
here, in a bounded deque (the firmware keeps no history), with the peak torque the node
saw during each. :func:`encode` gives the object's bytes, :func:`decode` reads them back
(the master's side, and the tests). Layout, little-endian (docs/block-transfer.md):

    header  u8 version (1), u8 record size (28), u16 record count
    record  u32 end time ms (firmware time), f32 duration s, f32 target deg,
            f32 end position deg (the controller's feedback), f32 efficiency estimate,
            f32 peak |torque| N m, u8 kind (0 close, 1 open), u8 end state (State),
            u8 feedback source (Source), u8 reserved (0)

Records are oldest first. A reader must take the record size from the header and ignore
bytes of a record past the fields it knows, so that a later version may append fields.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from typing import NamedTuple

from sva.firmware import StrokeStart, StrokeSummary

VERSION = 1
#: Strokes kept; 4 + 32 * 28 = 900 bytes when full, more than one 127-segment sub-block.
CAPACITY = 32
_HEADER = struct.Struct("<BBH")
_RECORD = struct.Struct("<LfffffBBBx")
RECORD_SIZE = _RECORD.size
_KINDS = {"close": 0, "open": 1}


class StrokeRecord(NamedTuple):
    """One stroke of the log, as the object carries it."""

    t_end_ms: int
    duration: float
    target: float
    end_position: float
    eta_estimate: float
    peak_torque: float
    kind: str
    end_state: int
    feedback_source: int


class StrokeLog:
    """The last :data:`CAPACITY` strokes; fed by the firmware's stroke listener and the
    application's status each period."""

    def __init__(self, capacity: int = CAPACITY) -> None:
        if not 1 <= capacity <= 0xFFFF:
            raise ValueError(f"stroke log capacity must be 1..65535, not {capacity!r}")
        self.records: deque[StrokeRecord] = deque(maxlen=capacity)
        self._peak = 0.0
        #: Bumped at every stroke recorded: the object needs writing again.
        self.generation = 0

    def observe_torque(self, torque: float) -> None:
        """The torque the node reports this period (its peak over a stroke is logged)."""
        if math.isfinite(torque):
            self._peak = max(self._peak, abs(torque))

    def on_stroke(self, event: StrokeStart | StrokeSummary) -> None:
        if isinstance(event, StrokeStart):
            self._peak = 0.0
            return
        self.records.append(StrokeRecord(
            t_end_ms=max(0, min(0xFFFFFFFF, round(event.t_end * 1000))),
            duration=event.t_end - event.t_start,
            target=event.target,
            end_position=event.feedback_end,
            eta_estimate=event.eta_estimate,
            peak_torque=self._peak,
            kind=event.kind,
            end_state=int(event.end_state),
            feedback_source=int(event.feedback_source),
        ))
        self._peak = 0.0
        self.generation += 1

    def encode(self) -> bytes:
        return encode(self.records)


def encode(records: deque[StrokeRecord] | list[StrokeRecord]) -> bytes:
    out = bytearray(_HEADER.pack(VERSION, RECORD_SIZE, len(records)))
    for r in records:
        out += _RECORD.pack(r.t_end_ms, r.duration, r.target, r.end_position, r.eta_estimate,
                            r.peak_torque, _KINDS[r.kind], r.end_state, r.feedback_source)
    return bytes(out)


def decode(data: bytes) -> list[StrokeRecord]:
    """The records of a stroke log object; ValueError if ``data`` is not one."""
    if len(data) < _HEADER.size:
        raise ValueError(f"stroke log of {len(data)} bytes: no header")
    version, size, count = _HEADER.unpack_from(data)
    if version != VERSION:
        raise ValueError(f"stroke log version {version}, not {VERSION}")
    if size < RECORD_SIZE:
        raise ValueError(f"stroke log record size {size} < {RECORD_SIZE}")
    if len(data) != _HEADER.size + count * size:
        raise ValueError(f"stroke log of {len(data)} bytes for {count} records of {size}")
    kinds = {v: k for k, v in _KINDS.items()}
    records = []
    for i in range(count):
        fields = _RECORD.unpack_from(data, _HEADER.size + i * size)
        kind = kinds.get(fields[6])
        if kind is None:
            raise ValueError(f"stroke log record {i}: kind {fields[6]}")
        t_end_ms, duration, target, end, eta, torque, _, state, source = fields
        records.append(StrokeRecord(t_end_ms, duration, target, end, eta, torque, kind,
                                    state, source))
    return records
