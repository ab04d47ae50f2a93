"""The stroke log (object 0x2600): the node's bounded record of the firmware's strokes, its
binary layout, and the application's hook that fills it."""

from __future__ import annotations

import struct
from collections.abc import Callable

import can
import pytest

from canutil import FakeClock
from sva.firmware import StrokeStart, StrokeSummary
from sva.node import strokelog
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.node.strokelog import StrokeLog
from sva.profile import Command, Source, State, Sva
from sva.world import World


def summary(i: int, kind: str = "open") -> StrokeSummary:
    return StrokeSummary(kind=kind, t_start=10.0 * i, t_end=10.0 * i + 8.5, target=90.0,
                         end_state=State.S5_OPEN, twin_end=89.8, sensor_end=89.9,
                         feedback_end=89.9, feedback_source=Source.SENSOR, eta_estimate=0.8,
                         eta_variance=0.01)


def test_the_log_keeps_the_last_strokes_oldest_first() -> None:
    log = StrokeLog(capacity=3)
    for i in range(5):
        log.on_stroke(StrokeStart("open", 10.0 * i, 90.0))
        log.observe_torque(-100.0 - i)  # the peak is of |torque|
        log.observe_torque(float("nan"))  # no reading: ignored
        log.on_stroke(summary(i))
    assert [r.t_end_ms for r in log.records] == [28_500, 38_500, 48_500]
    assert [r.peak_torque for r in log.records] == [102.0, 103.0, 104.0]
    assert log.generation == 5
    decoded = strokelog.decode(log.encode())
    assert [r.t_end_ms for r in decoded] == [r.t_end_ms for r in log.records]
    assert strokelog.encode(decoded) == log.encode()  # REAL32 fields: compare as stored


def test_a_new_stroke_starts_its_peak_afresh() -> None:
    log = StrokeLog()
    log.observe_torque(500.0)  # before any stroke (a hold, say)
    log.on_stroke(StrokeStart("close", 0.0, 0.0))
    log.observe_torque(40.0)
    log.on_stroke(summary(0, "close"))
    assert log.records[0].peak_torque == 40.0 and log.records[0].kind == "close"


def test_layout_is_the_documented_one() -> None:
    log = StrokeLog()
    log.on_stroke(summary(1))
    data = log.encode()
    assert data[:4] == bytes([1, 28]) + struct.pack("<H", 1)
    assert len(data) == 4 + 28
    t_end, duration, target, end, eta, torque, kind, state, source, reserved = struct.unpack(
        "<LfffffBBBB", data[4:])
    assert (t_end, kind, state, source, reserved) == (18_500, 1, State.S5_OPEN, 0, 0)
    assert (duration, target, end, eta, torque) == pytest.approx((8.5, 90.0, 89.9, 0.8, 0.0))
    assert strokelog.encode([]) == bytes([1, 28, 0, 0])


@pytest.mark.parametrize("data, what", [
    (b"\x01\x1c", "no header"),
    (bytes([2, 28, 0, 0]), "version"),
    (bytes([1, 20, 0, 0]), "record size"),
    (bytes([1, 28, 2, 0]) + bytes(28), "bytes for 2 records"),
    (bytes([1, 28, 1, 0]) + bytes(24) + bytes([7, 0, 0, 0]), "kind 7"),
])
def test_decode_refuses_what_is_not_a_stroke_log(data: bytes, what: str) -> None:
    with pytest.raises(ValueError, match=what):
        strokelog.decode(data)


def test_decode_skips_fields_a_later_version_appends() -> None:
    log = StrokeLog()
    log.on_stroke(summary(1))
    data = log.encode()
    longer = bytes([1, 32, 1, 0]) + data[4:] + b"\xAA" * 4
    assert strokelog.encode(strokelog.decode(longer)) == data


def test_capacity_is_checked() -> None:
    with pytest.raises(ValueError, match="capacity"):
        StrokeLog(capacity=0)


def test_the_node_logs_each_stroke_in_the_object(
        bus_factory: Callable[[], can.BusABC]) -> None:
    clock = FakeClock()
    node = ActuatorNode(bus_factory(), 0x20, default_eds_path(), io=World(), clock=clock)
    node.device.start()
    try:
        def log() -> list[strokelog.StrokeRecord]:
            return strokelog.decode(node.device.get_value(*Sva.STROKE_LOG.key))

        assert log() == []  # the object is a valid, empty log from the start
        for count, command, end in ((1, Command.OPEN, State.S5_OPEN),
                                    (2, Command.CLOSE, State.S4_CLOSED)):
            assert node._veto(*Sva.COMMAND.key, int(command)) is None
            for _ in range(10_000):  # 100 s of firmware time at most
                assert node.step(clock.advance(node.firmware.dt))
                if len(log()) == count:
                    break
            assert len(log()) == count and node.firmware.state == end
        first, second = log()
        assert (first.kind, first.end_state, second.kind, second.end_state) == (
            "open", State.S5_OPEN, "close", State.S4_CLOSED)
        assert first.end_position == pytest.approx(90.0, abs=2.0)
        assert second.end_position == pytest.approx(0.0, abs=2.0)
        assert first.peak_torque > 20.0 and second.t_end_ms > first.t_end_ms
        assert 0.0 < first.duration < 100.0
    finally:
        node.stop()
