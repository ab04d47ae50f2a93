"""The valve signature: torque against angle over the last completed stroke, DOMAIN 0x2601.

Condition monitoring compares a valve's signatures stroke to stroke: a rising breakaway
torque (the torque as the valve starts to move) or a rising torque over the travel shows
wear, friction or a sticking seat long before the valve fails to stroke. The node records,
while a stroke runs, one point (reported position, reported torque) per :data:`STEP_DEG` of
travel; when the firmware reports the stroke's end the points become the signature served
in the object. The first point is the breakaway point: of the periods before the valve has
moved :data:`STEP_DEG` from where it started, the one with the largest |torque| (the motor
builds up torque while the valve is still on its seat; the first period of a stroke has
almost none). A stroke in progress is never served: the object keeps the last completed
one until the next completes. Layout, little-endian (docs/block-transfer.md):

    header  u8 version (1), u8 point size (8), u16 point count, u8 kind (0 close, 1 open,
            0xFF no stroke yet), 3 reserved (0), u32 end time ms (firmware time),
            f32 duration s
    point   f32 angle deg, f32 torque N m

At most :data:`MAX_POINTS` points, in the order the valve moved. A reader must take the point
size from the header and ignore the bytes of a point past the fields it knows, so that a
later version may append fields.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from sva.firmware import StrokeStart, StrokeSummary

VERSION = 1
#: Degrees of travel between two points (90 deg of stroke: 181 points).
STEP_DEG = 0.5
#: Points served at most: 16 + 256 * 8 = 2064 bytes, three 127-segment sub-blocks.
MAX_POINTS = 256
_HEADER = struct.Struct("<BBHB3xLf")
_POINT = struct.Struct("<ff")
POINT_SIZE = _POINT.size
HEADER_SIZE = _HEADER.size
_KINDS = {"close": 0, "open": 1}
_NO_STROKE = 0xFF


class Point(NamedTuple):
    angle: float  # deg, the position the node reported
    torque: float  # N m, the torque the node reported


class Signature(NamedTuple):
    """The signature of one completed stroke, as the object carries it."""

    kind: str  # "open" or "close"
    t_end_ms: int
    duration: float
    points: list[Point]


def decimate(points: list[Point], limit: int = MAX_POINTS) -> list[Point]:
    """``points`` thinned to at most ``limit``, evenly over the list, first and last kept
    (the first is the breakaway point, the last the end of travel)."""
    n = len(points)
    if n <= limit:
        return list(points)
    if limit < 2:
        return points[:limit]
    return [points[round(i * (n - 1) / (limit - 1))] for i in range(limit)]


class SignatureRecorder:
    """Records the stroke in progress and keeps the last completed one; fed by the firmware's
    stroke listener and the application's status each period."""

    def __init__(self, step: float = STEP_DEG, max_points: int = MAX_POINTS) -> None:
        if not (math.isfinite(step) and step > 0.0):
            raise ValueError(f"signature step must be a positive number of deg, not {step!r}")
        if not 2 <= max_points <= 0xFFFF:
            raise ValueError(f"signature max_points must be 2..65535, not {max_points!r}")
        self.step = step
        self.max_points = max_points
        #: The last completed stroke's signature; None until a stroke completes.
        self.last: Signature | None = None
        self._points: list[Point] = []
        self._active = False
        self._step = step
        self._last_angle = math.nan

    def observe(self, position: float, torque: float) -> None:
        """The position and torque the node reports this period: a point of the stroke in
        progress once the valve has moved :data:`STEP_DEG` from the last point."""
        if not self._active or not (math.isfinite(position) and math.isfinite(torque)):
            return
        if self._points and abs(position - self._last_angle) < self._step:
            if len(self._points) == 1 and abs(torque) > abs(self._points[0].torque):
                self._points[0] = Point(position, torque)  # breakaway: the peak before travel
            return
        self._points.append(Point(position, torque))
        self._last_angle = position
        if len(self._points) >= 2 * self.max_points:
            # A valve that hunts back and forth keeps adding points: halve them and the
            # resolution, so that the memory a stroke takes stays bounded however long it is.
            del self._points[1::2]
            self._step *= 2.0

    def on_stroke(self, event: StrokeStart | StrokeSummary) -> None:
        if isinstance(event, StrokeStart):
            self._points = []
            self._active = True
            self._step = self.step
            return
        if not self._active:  # the start was lost (NMT reset node): nothing to serve
            return
        self.last = Signature(
            kind=event.kind,
            t_end_ms=max(0, min(0xFFFFFFFF, round(event.t_end * 1000))),
            duration=event.t_end - event.t_start,
            points=decimate(self._points, self.max_points),
        )
        self.abandon()

    def abandon(self) -> None:
        """Drop the stroke in progress (the firmware restarted: its end will not come)."""
        self._points = []
        self._active = False

    def encode(self) -> bytes:
        return encode(self.last)


def encode(signature: Signature | None) -> bytes:
    """The object's bytes; ``None`` (no stroke yet) is a header with no points."""
    if signature is None:
        return _HEADER.pack(VERSION, POINT_SIZE, 0, _NO_STROKE, 0, 0.0)
    if len(signature.points) > 0xFFFF:
        raise ValueError(f"signature of {len(signature.points)} points: at most 65535")
    out = bytearray(_HEADER.pack(VERSION, POINT_SIZE, len(signature.points),
                                 _KINDS[signature.kind], signature.t_end_ms, signature.duration))
    for p in signature.points:
        out += _POINT.pack(p.angle, p.torque)
    return bytes(out)


def decode(data: bytes) -> Signature | None:
    """The signature of a valve signature object (None: no stroke yet); ValueError if
    ``data`` is not one."""
    if len(data) < HEADER_SIZE:
        raise ValueError(f"valve signature of {len(data)} bytes: no header")
    version, size, count, kind_code, t_end_ms, duration = _HEADER.unpack_from(data)
    if version != VERSION:
        raise ValueError(f"valve signature version {version}, not {VERSION}")
    if size < POINT_SIZE:
        raise ValueError(f"valve signature point size {size} < {POINT_SIZE}")
    if len(data) != HEADER_SIZE + count * size:
        raise ValueError(f"valve signature of {len(data)} bytes for {count} points of {size}")
    if kind_code == _NO_STROKE:
        if count:
            raise ValueError(f"valve signature with no stroke but {count} points")
        return None
    kind = {v: k for k, v in _KINDS.items()}.get(kind_code)
    if kind is None:
        raise ValueError(f"valve signature kind {kind_code}")
    points = [Point(*_POINT.unpack_from(data, HEADER_SIZE + i * size)) for i in range(count)]
    return Signature(kind, t_end_ms, duration, points)


def summary(signature: Signature) -> dict[str, object]:
    """What condition monitoring compares stroke to stroke: the peak |torque| and its angle,
    and the breakaway torque (|torque| at the first point, as the valve starts to move)."""
    result: dict[str, object] = {"kind": signature.kind, "t_end_ms": signature.t_end_ms,
                                 "duration": signature.duration,
                                 "points": len(signature.points), "peak_torque": None,
                                 "peak_angle": None, "breakaway_torque": None}
    if signature.points:
        peak = max(signature.points, key=lambda p: abs(p.torque))
        result.update(peak_torque=abs(peak.torque), peak_angle=peak.angle,
                      breakaway_torque=abs(signature.points[0].torque))
    return result
