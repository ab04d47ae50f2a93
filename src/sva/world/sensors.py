"""Sensor models: 0-10 V analogue transmitters with noise, ADC quantisation and injectable faults.

A sensor maps its engineering range linearly onto 0..10 V; the ADC clips to the rails and
quantises.  Faults act on the transmitter output before the ADC, so a dead transmitter (0 V)
reads the bottom of the range (-30 deg for the position sensor: the paper's signature).
Noise comes from a seeded :class:`numpy.random.Generator`, drawn in blocks for speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sva.config.schema import SensorParams
from sva.profile import FaultKind


@dataclass(frozen=True, slots=True)
class Fault:
    """A sensor fault: ``kind`` with its ``value`` (engineering units; per second for DRIFT)."""

    kind: FaultKind
    value: float = 0.0
    start: float = 0.0  # s, simulated time the fault began (DRIFT grows from here)

    def __post_init__(self) -> None:
        if self.kind == FaultKind.NOISE_BURST and self.value < 0.0:
            raise ValueError("noise burst amplitude must be >= 0")


class NoiseSource:
    """Standard-normal samples from a seeded generator, drawn in blocks."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def normal(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        value = self._buf[self._i]
        self._i += 1
        return value


class AnalogueSensor:
    """One analogue sensor channel with its fault injection."""

    def __init__(self, params: SensorParams, noise: NoiseSource) -> None:
        self.params = params
        self._noise = noise
        self._span = params.range_hi - params.range_lo
        self._levels = 2**params.adc_bits - 1
        self.fault: Fault | None = None
        self._last = params.range_lo
        self._spike_done = False

    def inject(self, fault: Fault) -> None:
        self.fault = fault
        self._spike_done = False

    def clear(self) -> None:
        self.fault = None

    def read(self, true_value: float, t: float) -> float:
        """Sample the sensor at time t for the physical value ``true_value``."""
        p = self.params
        value = true_value + p.noise_std * self._noise.normal()
        f = self.fault
        if f is not None:
            kind = f.kind
            if kind == FaultKind.STUCK:
                value = f.value
            elif kind == FaultKind.ZERO_VOLT:
                value = p.range_lo
            elif kind == FaultKind.BIAS:
                value += f.value
            elif kind == FaultKind.DRIFT:
                value += f.value * (t - f.start)
            elif kind == FaultKind.NOISE_BURST:
                value += f.value * self._noise.normal()
            elif kind == FaultKind.SPIKE:
                if not self._spike_done:
                    value += f.value
                    self._spike_done = True
            elif kind == FaultKind.FROZEN:
                return self._last
        # 0-10 V transmitter into the ADC: clip to the rails, quantise.
        if not math.isfinite(value):  # a broken transmitter saturates; NaN reads bottom
            value = p.range_hi if value > 0.0 else p.range_lo
        code = round((value - p.range_lo) / self._span * self._levels)
        code = min(max(code, 0), self._levels)
        reading = p.range_lo + code * self._span / self._levels
        self._last = reading
        return reading

    def voltage(self, reading: float) -> float:
        """The transmitter voltage corresponding to a reading (for diagnostics)."""
        return 10.0 * (reading - self.params.range_lo) / self._span
