"""Detectors and the redundancy manager: latency, false-alarm rate, switching rules."""

from __future__ import annotations

import numpy as np
import pytest

from sva.config.schema import SensorParams
from sva.profile import FaultKind, Source
from sva.redundancy.detectors import Observation, OutOfRangeDetector, StuckAtDetector, Verdict
from sva.redundancy.manager import FLAG_FAULTY, FLAG_SUBSTITUTED, SensorChannel
from sva.world.sensors import AnalogueSensor, Fault, NoiseSource

DT = 0.01
POS = SensorParams(-30.0, 120.0, 0.03, 14)


def position_sensor(seed: int) -> AnalogueSensor:
    return AnalogueSensor(POS, NoiseSource(np.random.default_rng(seed)))


def stuck() -> StuckAtDetector:
    return StuckAtDetector(0.3, max(0.05, 2 * POS.quantum), min_motion=1.0)


def latency(det, sensor: AnalogueSensor, fault: Fault, moving: bool) -> float | None:
    """Seconds from injection to the first FAULT verdict (None if never within 5 s)."""
    t, angle, path = 0.0, 40.0, 0.0
    for _ in range(200):  # fill the window healthy
        t += DT
        angle += 9.5 * DT if moving else 0.0
        path += 9.5 * DT if moving else 0.0
        assert det.update(Observation(t, sensor.read(angle, t), path)) != Verdict.FAULT
    sensor.inject(Fault(fault.kind, fault.value, t))
    t0 = t
    for _ in range(500):
        t += DT
        angle += 9.5 * DT if moving else 0.0
        path += 9.5 * DT if moving else 0.0
        if det.update(Observation(t, sensor.read(angle, t), path)) == Verdict.FAULT:
            return t - t0
    return None


@pytest.mark.parametrize(("kind", "value", "moving", "limit"), [
    (FaultKind.STUCK, 45.0, True, 0.31),
    (FaultKind.STUCK, 45.0, False, 0.31),  # flat line: no noise, even at rest
    (FaultKind.FROZEN, 0.0, True, 0.31),
    (FaultKind.ZERO_VOLT, 0.0, True, 0.31),
])
def test_stuck_at_latency(kind, value, moving, limit) -> None:
    lat = latency(stuck(), position_sensor(1), Fault(kind, value), moving)
    assert lat is not None and lat <= limit


def test_out_of_range_detects_zero_volt_within_debounce() -> None:
    lat = latency(OutOfRangeDetector(-6.0, 96.0, 3), position_sensor(2),
                  Fault(FaultKind.ZERO_VOLT), moving=True)
    assert lat == pytest.approx(3 * DT)


def test_out_of_range_ignores_a_single_spike() -> None:
    lat = latency(OutOfRangeDetector(-6.0, 96.0, 3), position_sensor(3),
                  Fault(FaultKind.SPIKE, 100.0), moving=False)
    assert lat is None


@pytest.mark.parametrize("moving", [False, True])
def test_no_false_alarm_in_a_healthy_noisy_hour(moving: bool) -> None:
    rng_sensor = position_sensor(4 + moving)
    det_s, det_r = stuck(), OutOfRangeDetector(-6.0, 96.0, 3)
    t, faults, angle, path, direction = 0.0, 0, 45.0, 0.0, 1.0
    for _ in range(360_000):  # one hour at 100 Hz
        t += DT
        if moving:
            angle += direction * 9.5 * DT
            path += direction * 9.5 * DT
            if angle > 89.0 or angle < 1.0:
                direction = -direction
        r = rng_sensor.read(angle, t)
        faults += det_s.update(Observation(t, r, path)) == Verdict.FAULT
        faults += det_r.update(Observation(t, r)) == Verdict.FAULT
    assert faults == 0


def channel() -> SensorChannel:
    return SensorChannel("position", [("stuck", 2, stuck()),
                                      ("range", 4, OutOfRangeDetector(-6.0, 96.0, 3))], 5.0)


def test_manager_substitutes_the_twin_and_recovers_only_on_evidence() -> None:
    ch = channel()
    sensor = position_sensor(6)
    t = 0.0
    for _ in range(100):
        t += DT
        assert ch.update(Observation(t, sensor.read(45.0, t), 0.0, 44.0), DT) != 44.0
    assert ch.source == Source.SENSOR
    sensor.inject(Fault(FaultKind.ZERO_VOLT, 0.0, t))
    for _ in range(3):
        t += DT
        value = ch.update(Observation(t, sensor.read(45.0, t), 0.0, 44.0), DT)
    assert ch.faulty and ch.source == Source.TWIN and value == 44.0
    assert ch.flags() & (FLAG_FAULTY | FLAG_SUBSTITUTED) == FLAG_FAULTY | FLAG_SUBSTITUTED
    sensor.clear()
    n = 0
    while ch.faulty:
        t += DT
        n += 1
        ch.update(Observation(t, sensor.read(45.0, t), 0.0, 44.0), DT)
        assert n < 1000
    assert n * DT == pytest.approx(5.0, abs=0.05)
    assert [e.kind for e in ch.events] == ["fault", "recovered"]


def test_manager_does_not_trust_a_sensor_on_silence() -> None:
    ch = channel()
    t = 0.0
    # a stuck sensor is flagged by the stuck detector; if it then never shows noise or
    # motion again, the manager keeps the twin indefinitely
    for _ in range(100):
        t += DT
        ch.update(Observation(t, 45.0 + 0.05 * np.sin(t * 50), 0.0, 45.0), DT)
    for _ in range(2000):
        t += DT
        ch.update(Observation(t, 45.0, 0.0, 45.0), DT)
    assert ch.faulty and ch.events[-1].kind == "fault"
