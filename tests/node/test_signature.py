"""The valve signature (object 0x2601): torque against angle over the last completed stroke,
its binary layout, its bounds, and the application's hooks that fill it."""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Callable

import can
import pytest

from canutil import FakeClock
from sva.firmware import StrokeStart, StrokeSummary
from sva.node import signature as sig
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.node.signature import Point, Signature, SignatureRecorder
from sva.profile import Command, Source, State, Sva
from sva.world import World


def summary(kind: str = "open", t_start: float = 10.0, t_end: float = 18.5) -> StrokeSummary:
    return StrokeSummary(kind=kind, t_start=t_start, t_end=t_end, target=90.0,
                         end_state=State.S5_OPEN, twin_end=89.8, sensor_end=89.9,
                         feedback_end=89.9, feedback_source=Source.SENSOR, eta_estimate=0.8,
                         eta_variance=0.01)


def f32(*values: float) -> tuple[float, ...]:
    """``values`` as the object stores them (REAL32)."""
    return struct.unpack(f"<{len(values)}f", struct.pack(f"<{len(values)}f", *values))


def stroke(recorder: SignatureRecorder, angles: list[float], kind: str = "open") -> None:
    recorder.on_stroke(StrokeStart(kind, 10.0, 90.0))
    for a in angles:
        recorder.observe(a, 100.0 + a)
    recorder.on_stroke(summary(kind))


def test_one_point_per_half_degree_of_travel() -> None:
    rec = SignatureRecorder()
    stroke(rec, [i * 0.1 for i in range(0, 101)])  # 0 .. 10 deg in 0.1 deg periods
    assert rec.last is not None
    angles = [p.angle for p in rec.last.points]
    # The first point: the largest torque before 0.5 deg of travel (the torque rises here).
    assert angles[0] == pytest.approx(0.4) and len(angles) == 21  # 0.4, 0.5, 1.0, ... 10.0
    assert angles[1:] == pytest.approx([0.5 * i for i in range(1, 21)])
    assert all(p.torque == pytest.approx(100.0 + p.angle) for p in rec.last.points)
    assert (rec.last.kind, rec.last.t_end_ms, rec.last.duration) == ("open", 18500, 8.5)


def test_encode_decode_round_trip() -> None:
    rec = SignatureRecorder()
    stroke(rec, [90.0 - i * 0.5 for i in range(181)], kind="close")
    data = rec.encode()
    assert len(data) == sig.HEADER_SIZE + 181 * sig.POINT_SIZE == 16 + 181 * 8
    decoded = sig.decode(data)
    assert decoded is not None and decoded.kind == "close" and len(decoded.points) == 181
    assert sig.encode(decoded) == data
    assert decoded.points[0] == Point(*f32(90.0, 190.0))
    assert data[:8] == bytes([1, 8, 181, 0, 0, 0, 0, 0])  # version, size, count, kind close


def test_no_stroke_yet_is_a_header_without_points() -> None:
    data = SignatureRecorder().encode()
    assert data == bytes([1, 8, 0, 0, 0xFF, 0, 0, 0]) + bytes(8)
    assert sig.decode(data) is None


def test_the_stroke_in_progress_is_not_served() -> None:
    rec = SignatureRecorder()
    stroke(rec, [0.0, 1.0, 2.0])
    first = rec.encode()
    rec.on_stroke(StrokeStart("close", 20.0, 0.0))
    for a in (2.0, 1.0):
        rec.observe(a, -50.0)
    assert rec.encode() == first  # the open stroke, until the close one completes
    rec.on_stroke(summary("close", 20.0, 22.0))
    last = sig.decode(rec.encode())
    assert last is not None and last.kind == "close" and [p.angle for p in last.points] == [
        2.0, 1.0]


def test_decimation_bounds_the_points_and_keeps_the_ends() -> None:
    rec = SignatureRecorder()
    angles = [i * 0.5 for i in range(1000)]  # 500 deg of travel: 1000 points before decimation
    stroke(rec, angles)
    assert rec.last is not None
    points = rec.last.points
    assert len(points) == sig.MAX_POINTS
    assert points[0].angle == 0.0 and points[-1].angle >= 490.0
    assert [p.angle for p in points] == sorted(p.angle for p in points)
    assert len(sig.encode(rec.last)) == 16 + 256 * 8


def test_a_hunting_valve_keeps_the_memory_bounded() -> None:
    rec = SignatureRecorder(max_points=8)
    rec.on_stroke(StrokeStart("open", 0.0, 90.0))
    for i in range(10_000):  # back and forth by 1 deg: a point every period
        rec.observe(float(i % 2), 1.0)
        assert len(rec._points) < 2 * 8
    rec.on_stroke(summary())
    assert rec.last is not None and 2 <= len(rec.last.points) <= 8


@pytest.mark.parametrize("limit", [2, 3, 256])
def test_decimate(limit: int) -> None:
    points = [Point(float(i), 0.0) for i in range(1000)]
    out = sig.decimate(points, limit)
    assert len(out) == limit and out[0] == points[0] and out[-1] == points[-1]
    assert sig.decimate(points[:limit], limit) == points[:limit]


def test_the_first_point_is_the_breakaway_peak() -> None:
    rec = SignatureRecorder()
    rec.on_stroke(StrokeStart("open", 0.0, 90.0))
    for angle, torque in ((0.0, 1.0), (0.1, 150.0), (-0.1, 250.0), (0.2, 240.0), (0.4, -90.0),
                          (0.6, 230.0), (0.7, 300.0), (1.1, 220.0)):
        rec.observe(angle, torque)
    rec.on_stroke(summary())
    assert rec.last is not None
    assert rec.last.points == [Point(-0.1, 250.0), Point(0.6, 230.0), Point(1.1, 220.0)]
    assert sig.summary(rec.last)["breakaway_torque"] == 250.0


def test_non_finite_readings_are_not_points() -> None:
    rec = SignatureRecorder()
    rec.on_stroke(StrokeStart("open", 0.0, 90.0))
    rec.observe(math.nan, 1.0)
    rec.observe(1.0, math.inf)
    rec.observe(2.0, 3.0)
    rec.on_stroke(summary())
    assert rec.last is not None and rec.last.points == [Point(2.0, 3.0)]


def test_an_end_without_its_start_is_not_served() -> None:
    rec = SignatureRecorder()
    rec.observe(1.0, 2.0)  # no stroke running: not recorded
    rec.on_stroke(summary())
    assert rec.last is None
    stroke(rec, [0.0])
    rec.on_stroke(StrokeStart("close", 0.0, 0.0))
    rec.abandon()  # NMT reset node: the firmware restarted and will not end this stroke
    rec.on_stroke(summary("close"))
    assert rec.last is not None and rec.last.kind == "open"


@pytest.mark.parametrize("data, what", [
    (b"\x01\x08", "no header"),
    (bytes([2, 8, 0, 0, 0xFF, 0, 0, 0]) + bytes(8), "version 2"),
    (bytes([1, 4, 0, 0, 0, 0, 0, 0]) + bytes(8), "point size 4"),
    (bytes([1, 8, 1, 0, 0, 0, 0, 0]) + bytes(8), "bytes for 1 points"),
    (bytes([1, 8, 1, 0, 7, 0, 0, 0]) + bytes(16), "kind 7"),
    (bytes([1, 8, 1, 0, 0xFF, 0, 0, 0]) + bytes(16), "no stroke but 1 points"),
])
def test_decode_refuses_what_is_not_a_signature(data: bytes, what: str) -> None:
    with pytest.raises(ValueError, match=what):
        sig.decode(data)


def test_a_reader_takes_the_point_size_from_the_header() -> None:
    signature = Signature("open", 1000, 1.0, [Point(1.0, 2.0), Point(3.0, 4.0)])
    data = sig.encode(signature)
    longer = bytearray(data[:16])
    longer[1] = 12  # a later version with one more f32 per point
    for i in range(2):
        longer += data[16 + 8 * i:24 + 8 * i] + b"\xAA" * 4
    assert sig.decode(bytes(longer)) == signature


def test_summary() -> None:
    signature = Signature("close", 5, 1.0, [Point(90.0, -40.0), Point(45.0, 10.0),
                                            Point(0.5, -120.0)])
    assert sig.summary(signature) == {
        "kind": "close", "t_end_ms": 5, "duration": 1.0, "points": 3, "peak_torque": 120.0,
        "peak_angle": 0.5, "breakaway_torque": 40.0}
    assert sig.summary(Signature("open", 0, 0.0, []))["peak_torque"] is None


def test_the_recorder_checks_its_bounds() -> None:
    with pytest.raises(ValueError, match="step"):
        SignatureRecorder(step=0.0)
    with pytest.raises(ValueError, match="max_points"):
        SignatureRecorder(max_points=1)


def test_a_stroke_on_the_node_fills_the_object(bus_factory: Callable[[], can.BusABC]) -> None:
    clock = FakeClock()
    node = ActuatorNode(bus_factory(), 0x20, default_eds_path(), io=World(), clock=clock)
    node.device.start()
    try:
        def served() -> Signature | None:
            return sig.decode(node.device.get_value(*Sva.VALVE_SIGNATURE.key))

        assert served() is None  # a valid object, "no stroke yet", from the start
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
        reported = set()
        for _ in range(10_000):  # 100 s of firmware time at most
            assert node.step(clock.advance(node.firmware.dt))
            reported.add(f32(node.status.position, node.status.torque))
            if node.firmware.state == State.S5_OPEN:
                break
            assert served() is None  # the stroke in progress is not served
        got = served()
        assert got is not None and node.firmware.state == State.S5_OPEN
        assert got.kind == "open" and 0.0 < got.duration < 100.0
        angles = [p.angle for p in got.points]
        assert min(angles) < 2.0 and max(angles) > 88.0  # the points span the stroke
        # One point per period once the valve has moved 0.5 deg: a period moves it a little
        # more than that at full speed, so a 90 deg stroke gives fewer than 181 points.
        # (the first point may be any period of the first 0.5 deg: the breakaway)
        gaps = [abs(b - a) for a, b in itertools.pairwise(angles[1:])]
        assert min(gaps) >= sig.STEP_DEG - 1e-4 and 120 <= len(angles) <= 181
        breakaway = max((t for a, t in reported if abs(a - angles[0]) < 0.5), key=abs)
        assert got.points[0].torque == breakaway > 100.0  # not the first period's torque
        assert all(tuple(p) in reported for p in got.points)  # each is a status of the stroke
        assert max(abs(p.torque) for p in got.points) > 20.0
        log = node.strokes.records[-1]
        assert got.t_end_ms == log.t_end_ms
    finally:
        node.stop()
