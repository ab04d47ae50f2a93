"""The residual detectors keep their windows in list rings (TwinAgreement, TwinRate's slopes)
and in three attributes (RoughnessDetector): over long runs, resets included, they give the
numbers of the same sums kept in deques (the windows' reference implementation here)."""

from __future__ import annotations

import math
import random
from collections import deque

from sva.redundancy.detectors import Observation
from sva.redundancy.residual import RoughnessDetector, TwinAgreement, _Slope


class _DequeSum:
    """TwinAgreement's running window sum, as it was kept in a deque."""

    def __init__(self, window: int) -> None:
        self.window = window
        self.buf: deque[float] = deque(maxlen=window)
        self.total = 0.0

    def add(self, r: float) -> float | None:
        if len(self.buf) == self.window:
            self.total -= self.buf[0]
        self.buf.append(r)
        self.total += r
        return self.total / self.window if len(self.buf) == self.window else None


class _DequeSlope:
    def __init__(self, n: int, dt: float) -> None:
        self.n = n
        self.scale = 1.0 / (dt * n * (n * n - 1) / 12.0)
        self.buf: deque[float] = deque(maxlen=n)
        self.i = -1
        self.s0 = self.s1 = 0.0

    def add(self, r: float) -> float | None:
        i = self.i = self.i + 1
        n = self.n
        full = len(self.buf) == n
        if full:
            old = self.buf[0]
            self.s0 -= old
            self.s1 -= (i - n) * old
        self.buf.append(r)
        self.s0 += r
        self.s1 += i * r
        if not full and len(self.buf) < n:
            return None
        c = i - 0.5 * (n - 1)
        return (self.s1 - c * self.s0) * self.scale


def test_twin_agreement_ring_is_the_deque_sum() -> None:
    rng = random.Random(5)
    window = 10
    det = TwinAgreement(0.05, window, 5.0)
    ref = _DequeSum(window)
    fulls = 0
    for k in range(5000):
        if k % 997 == 0:  # resets at arbitrary ring positions
            det.reset()
            ref = _DequeSum(window)
        r = rng.gauss(0.0, 0.05)
        det.update(Observation(0.01 * k, r, 0.0, 0.0, 0.1))
        mean = ref.add(r)
        assert det._sum == ref.total, k
        if mean is not None:
            fulls += 1
            assert det.last_ratio == abs(mean) / math.sqrt(0.1**2 + 0.05**2 / window), k
    assert fulls > 4000


def test_slope_ring_is_the_deque_slope() -> None:
    rng = random.Random(6)
    slope, ref = _Slope(7, 0.01), _DequeSlope(7, 0.01)
    slopes = 0
    for k in range(5000):
        if k % 613 == 0:
            slope.reset()
            ref = _DequeSlope(7, 0.01)
        r = rng.gauss(0.0, 1.0) + 0.01 * k
        got, want = slope.add(r), ref.add(r)
        assert got == want, k
        slopes += got is not None
    assert slopes > 4000


def test_roughness_keeps_the_last_three_values() -> None:
    rng = random.Random(8)
    det = RoughnessDetector(1.0, 5, 1e-3)
    x: deque[float] = deque(maxlen=3)
    total, n = 0.0, 0
    for k in range(3000):
        steady = k % 401 != 0
        v = rng.gauss(0.0, 1.0 if k < 1500 else 3.0)
        det.update(Observation(0.01 * k, v, steady=steady))
        if not steady:
            x.clear()
            total, n = 0.0, 0
            continue
        x.append(v)
        if len(x) < 3:
            continue
        d = x[2] - 2.0 * x[1] + x[0]
        total, n = total + d * d, n + 1
        if n >= 5:
            assert det.last_ratio == total / n / 6.0, k
            total, n = 0.0, 0
        assert det._sum == total and det._n == n, k
