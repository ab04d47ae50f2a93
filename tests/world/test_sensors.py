"""Sensor model: range, quantisation, noise, every injectable fault."""

from __future__ import annotations

import numpy as np
import pytest

from sva.config.schema import SensorParams
from sva.profile import FaultKind
from sva.world.sensors import AnalogueSensor, Fault, NoiseSource


@pytest.fixture
def sensor() -> AnalogueSensor:
    return AnalogueSensor(SensorParams(-30.0, 120.0, 0.03, 14),
                          NoiseSource(np.random.default_rng(7)))


def test_noise_and_quantisation(sensor: AnalogueSensor) -> None:
    r = np.array([sensor.read(45.0, 0.0) for _ in range(4000)])
    q = sensor.params.quantum
    assert abs(r.mean() - 45.0) < 0.003
    assert 0.025 < r.std() < 0.035
    assert np.allclose((r + 30.0) / q, np.round((r + 30.0) / q), atol=1e-6)


def test_clipped_to_the_transmitter_range(sensor: AnalogueSensor) -> None:
    assert sensor.read(500.0, 0.0) == pytest.approx(120.0)
    assert sensor.read(-500.0, 0.0) == pytest.approx(-30.0)


@pytest.mark.parametrize(("kind", "value", "check"), [
    (FaultKind.STUCK, 12.0, lambda r: np.allclose(r, r[0], atol=0.01) and abs(r[0] - 12) < .01),
    (FaultKind.ZERO_VOLT, 0.0, lambda r: np.allclose(r, -30.0)),
    (FaultKind.BIAS, 5.0, lambda r: abs(r.mean() - 50.0) < 0.01),
    (FaultKind.DRIFT, 2.0, lambda r: r[-1] - r[0] > 3.5),
    (FaultKind.NOISE_BURST, 3.0, lambda r: r.std() > 2.0),
    (FaultKind.SPIKE, 40.0, lambda r: r[0] > 80.0 and abs(r[1:].mean() - 45.0) < 0.01),
    (FaultKind.FROZEN, 0.0, lambda r: np.all(r == r[0])),
])
def test_fault_signatures(sensor: AnalogueSensor, kind: FaultKind, value: float, check) -> None:
    sensor.read(45.0, 0.0)
    sensor.inject(Fault(kind, value, start=0.0))
    t = np.arange(200) * 0.01
    true = 45.0 + t * (5.0 if kind == FaultKind.FROZEN else 0.0)
    r = np.array([sensor.read(v, tt) for v, tt in zip(true, t, strict=True)])
    assert check(r)
    sensor.clear()
    assert abs(sensor.read(45.0, 3.0) - 45.0) < 0.2
