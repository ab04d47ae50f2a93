"""Sensor model: range, quantisation, noise, every injectable fault."""

from __future__ import annotations

import math
import random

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


def _adc_with_round(p: SensorParams, value: float) -> float:
    """The ADC as written with round() (what AnalogueSensor.adc's written-out rounding must
    give, to the bit)."""
    if not math.isfinite(value):
        value = p.range_hi if value > 0.0 else p.range_lo
    span, levels = p.range_hi - p.range_lo, 2**p.adc_bits - 1
    code = min(max(round((value - p.range_lo) / span * levels), 0), levels)
    return p.range_lo + code * span / levels


@pytest.mark.parametrize("params", [SensorParams(0.0, 1023.0, 0.0, 10),
                                    SensorParams(-30.0, 120.0, 0.03, 14),
                                    SensorParams(-1000.0, 1000.0, 1.5, 24)])
def test_adc_rounds_as_round_does_ties_to_even(params: SensorParams) -> None:
    sensor = AnalogueSensor(params, NoiseSource(np.random.default_rng(0)))
    rng = random.Random(4)
    lo, hi = params.range_lo, params.range_hi
    levels = 2**params.adc_bits - 1
    step = (hi - lo) / levels
    values = [lo, hi, lo - 1.0, hi + 1.0, -math.inf, math.inf, math.nan, 1e300, -1e300,
              lo + 0.5 * step, hi - 0.5 * step]
    values += [lo + (k + 0.5) * step for k in range(0, levels, max(1, levels // 3000))]
    values += [rng.uniform(lo - 10.0, hi + 10.0) for _ in range(20000)]
    ties = 0
    for v in values:
        assert sensor.adc(v) == _adc_with_round(params, v), v
        if math.isfinite(v):
            q = (v - lo) / (hi - lo) * levels
            ties += 0.0 < q < levels and q % 1.0 == 0.5
    assert ties > 100  # exact ties were among them (both parities)
