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

from sva.config.schema import RPM, SensorParams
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

    def normals(self, n: int) -> list[float]:
        """The next ``n`` samples: the same numbers as ``n`` calls of :meth:`normal`."""
        i = self._i
        if i + n <= len(self._buf):
            self._i = i + n
            return self._buf[i:i + n]
        return [self.normal() for _ in range(n)]


class FaultState:
    """An injectable fault on one measurement channel (shared by every kind of channel).

    Applied to the transmitter output before any ADC. A fault that needs randomness (the
    noise burst) draws from the channel's own noise source, and only while it is active,
    so a run without faults draws exactly the same numbers as before faults existed.
    """

    __slots__ = ("_noise", "_spike_done", "fault")

    def __init__(self, noise: NoiseSource) -> None:
        self.fault: Fault | None = None
        self._noise = noise
        self._spike_done = False

    def inject(self, fault: Fault) -> None:
        self.fault = fault
        self._spike_done = False

    def clear(self) -> None:
        self.fault = None

    def apply(self, f: Fault, value: float, t: float, last: float) -> tuple[float, bool]:
        """``value`` with fault ``f`` applied; the flag says "return ``last`` as it is"."""
        kind = f.kind
        if kind == FaultKind.STUCK:
            return f.value, False
        if kind == FaultKind.ZERO_VOLT:
            return -math.inf, False  # the bottom of the range, whatever the channel's
        if kind == FaultKind.BIAS:
            return value + f.value, False
        if kind == FaultKind.DRIFT:
            return value + f.value * (t - f.start), False
        if kind == FaultKind.NOISE_BURST:
            return value + f.value * self._noise.normal(), False
        if kind == FaultKind.SPIKE:
            if not self._spike_done:
                self._spike_done = True
                return value + f.value, False
            return value, False
        if kind == FaultKind.FROZEN:
            return last, True
        return value, False


class AnalogueSensor(FaultState):
    """One analogue sensor channel with its fault injection."""

    __slots__ = ("_hi", "_last", "_levels", "_lo", "_span", "noise_std", "params")

    def __init__(self, params: SensorParams, noise: NoiseSource) -> None:
        super().__init__(noise)
        self.params = params
        # The parameters as plain attributes: read() runs for every sensor every period.
        self._lo, self._hi, self.noise_std = params.range_lo, params.range_hi, params.noise_std
        self._span = params.range_hi - params.range_lo
        # Typed: ``2**bits`` is Any to mypy, and a compiled adc() would do all of its
        # arithmetic on Python objects.
        self._levels: int = 2**params.adc_bits - 1
        self._last = params.range_lo

    def read(self, true_value: float, t: float) -> float:
        """Sample the sensor at time t for the physical value ``true_value``."""
        lo = self._lo
        value = true_value + self.noise_std * self._noise.normal()
        f = self.fault
        if f is not None:
            value, hold = self.apply(f, value, t, self._last)
            if hold:
                return value
            if value == -math.inf:  # 0 V: exactly the bottom of the range
                value = lo
        return self.adc(value)

    def adc(self, value: float) -> float:
        """A transmitter's output ``value`` (noise included) through the ADC: the 0-10 V
        signal clipped to the rails and quantised; what :meth:`read` returns without a fault
        (the world samples every sensor at once)."""
        lo = self._lo
        # A broken transmitter saturates; NaN reads bottom. (isinf/isnan, not isfinite: those
        # two are C primitives of a compiled build, isfinite a call through the module.)
        if math.isinf(value) or math.isnan(value):
            value = self._hi if value > 0.0 else lo
        span, levels = self._span, self._levels
        q = (value - lo) / span * levels
        if 0.0 < q < levels:
            # round(q) inside the range (the usual case), written out: in a compiled build
            # round() is a call through the builtins module. Exact: the fraction of
            # 0 < q < 2**24 is exact, and ties go to the even code as round()'s do.
            code = int(q)
            frac = q - code
            if frac > 0.5 or (frac == 0.5 and code & 1):
                code += 1
        else:
            code = round(q)
            if code < 0:
                code = 0
            elif code > levels:
                code = levels
        reading = lo + code * span / levels
        self._last = reading
        return reading

    def voltage(self, reading: float) -> float:
        """The transmitter voltage corresponding to a reading (for diagnostics)."""
        return 10.0 * (reading - self.params.range_lo) / self._span


class SpeedSensor(FaultState):
    """The drive's motor speed measurement (a count over the period: digital, no ADC), rad/s.

    Fault values are in rpm, the unit the drive reports; a ZERO_VOLT fault (encoder signal
    lost) reads 0.
    """

    __slots__ = ("_last", "noise_std")

    def __init__(self, noise_std: float, noise: NoiseSource) -> None:
        super().__init__(noise)
        self.noise_std = noise_std  # rad/s
        self._last = 0.0

    def read(self, true_value: float, t: float) -> float:
        value = true_value + self.noise_std * self._noise.normal()
        f = self.fault
        if f is not None:
            scaled = Fault(f.kind, f.value * RPM, f.start)
            value, hold = self.apply(scaled, value, t, self._last)
            if hold:
                return value
            if not math.isfinite(value):
                value = 0.0
        self._last = value
        return value
