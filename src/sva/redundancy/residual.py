"""Residual-based detection: faults a stuck-at or range check cannot see (bias, drift, noise).

Four tests, each with a false-alarm rate designed from the configuration (sensor noise, the
twin's own variance, a stated false alarms per hour), not from hand-tuned thresholds:

* :class:`RestCusum` - at rest the valve does not move (the drive is stopped, the cylinder
  blocked), so the true value is constant: the reading must stay at its own level, measured
  over the first ``n_ref`` samples of the rest. A two-sided CUSUM on
  ``z = (x - reference) / sigma`` with slack ``k`` catches a bias step within a few samples and
  a drift of 0.1 deg/s within about half a second. Its threshold ``h`` comes from Siegmund's
  approximation of the in-control average run length (:func:`cusum_threshold`), with ``k``
  reduced by the reference's own uncertainty (3 / sqrt(n_ref) sigma) so that an unlucky
  reference cannot eat the margin.
* :class:`TwinAgreement` - the reading against the twin: the mean residual over a short
  window must lie within ``n_sigma`` standard deviations of the twin's (systematic) error plus
  the noise of the mean. The twin's error is not white noise: it is one draw per stroke that
  grows with the path travelled since the twin was anchored (see the firmware's
  ``TwinUncertainty``). So the false-alarm design is per stroke: P(|N(0,1)| > n_sigma).
* :class:`TwinRate` - in steady motion, the least-squares slope of the residual (reading -
  twin) over a sliding window must lie within ``n_sigma`` standard deviations of the twin's
  rate error (its flow model's relative error times the speed, one draw per stroke like the
  level) plus the slope's noise. The level test's allowance grows with the path travelled
  since the twin was anchored (about 1.5 deg in mid-stroke); the slope's does not, so a drift
  of a few tenths of a degree per second is found in motion before it has built a large bias.
  The windows are kept short for fast drifts and long for slow ones.
* :class:`RoughnessDetector` - noise faults: the second difference of the reading
  ``d = x_k - 2 x_{k-1} + x_{k-2}`` cancels a smooth motion and has variance ``6 sigma^2`` for
  white noise. Over non-overlapping blocks of ``n`` samples, ``mean(d^2) / (6 sigma^2)`` is
  about chi-square with ``nu = n / 1.944`` degrees of freedom divided by ``nu`` (the squares of
  an MA(2) process are correlated: 1 + 2 (rho1^2 + rho2^2) = 1.944); the threshold is its
  upper quantile at the block false-alarm probability.

Each detector sets :attr:`onset` when it returns FAULT: its estimate of when the fault began
(the CUSUM's change point; the last time the residual was under half the threshold; the
block's start).
"""

from __future__ import annotations

import functools
import heapq
import math
from collections.abc import Callable

from sva.redundancy.detectors import FAULT, IDLE, OK, UNKNOWN, Detector, Observation, Verdict

#: Correction of Siegmund's approximation (Siegmund 1985, for normal observations).
_SIEGMUND = 1.166
#: Variance inflation of the squares of a second difference of white noise (lags 1, 2).
_MA2_INFLATION = 1.0 + 2.0 * ((4.0 / 6.0) ** 2 + (1.0 / 6.0) ** 2)


def cusum_arl0(k: float, h: float) -> float:
    """In-control average run length (samples) of a one-sided CUSUM on N(0,1) samples."""
    a = 2.0 * k * (h + _SIEGMUND)
    return (math.exp(a) - a - 1.0) / (2.0 * k * k)


def cusum_threshold(k: float, arl0: float) -> float:
    """The threshold ``h`` of a one-sided CUSUM with slack ``k`` (in sigma) whose in-control
    average run length is ``arl0`` samples (bisection on :func:`cusum_arl0`)."""
    if not k > 0.0 or not arl0 > 1.0:
        raise ValueError("k must be > 0 and arl0 > 1")
    lo, hi = 0.0, 1.0
    while cusum_arl0(k, hi) < arl0:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if cusum_arl0(k, mid) < arl0:
            lo = mid
        else:
            hi = mid
    return hi


_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)

# The 15-point Kronrod rule and the 7-point Gauss rule it extends (QUADPACK's QK15), on
# [-1, 1]: the nodes from the centre out (0, then +-x), their Kronrod weights, and the Gauss
# weights of the nodes 0, +-x[2], +-x[4], +-x[6].
_XK = (0.0, 0.207784955007898467600689403773245, 0.405845151377397166906606412076961,
       0.586087235467691130294144845693013, 0.741531185599394439863864773280788,
       0.864864423359769072789712788640926, 0.949107912342758524526189684047851,
       0.991455371120812639206854697526329)
_WK = (0.209482141084727828012999174891714, 0.204432940075298892414161999234649,
       0.190350578064785409913256402421014, 0.169004726639267902826583426598550,
       0.140653259715525918745189590510238, 0.104790010322250183839876322541518,
       0.063092092629978553290700663189204, 0.022935322010529224963732008058970)
_WG = (0.417959183673469387755102040816327, 0.381830050505118944950369775488975,
       0.279705391489276667901467771423780, 0.129484966168869693270611432679082)


def _kronrod15(f: Callable[[float], float], a: float, b: float) -> tuple[float, float]:
    """(the 15-point Kronrod estimate of the integral of f over [a, b], |Kronrod - Gauss|)."""
    c, h = 0.5 * (a + b), 0.5 * (b - a)
    f0 = f(c)
    k, g = _WK[0] * f0, _WG[0] * f0
    for i in range(1, 8):
        pair = f(c - h * _XK[i]) + f(c + h * _XK[i])
        k += _WK[i] * pair
        if i % 2 == 0:
            g += _WG[i // 2] * pair
    return k * h, abs(k - g) * h


def integrate_adaptive(f: Callable[[float], float], a: float, b: float, *, panels: int = 40,
                       rel_tol: float = 1e-12, max_panels: int = 4000) -> float:
    """The integral of a smooth ``f`` over [a, b] to a relative accuracy ``rel_tol``: 15-point
    Kronrod rules on ``panels`` equal panels (none narrower than the integrand's features, so
    that no peak falls between the nodes), then the panel with the largest error estimate
    (|Kronrod - Gauss|, pessimistic for a smooth f) halved until their sum is within
    ``rel_tol`` of the result. Raises ArithmeticError past ``max_panels``.

    Why not scipy's ``quad``: its absolute tolerance (1.5e-8 by default) is far above the
    probabilities of :func:`range_below_probability` (about 3e-10 per window at 1e-4 false
    alarms per hour), which it then returned from 2-6 subintervals, off by up to 13 %."""
    step = (b - a) / panels
    heap = []
    for i in range(panels):
        lo, hi = a + i * step, a + (i + 1) * step
        value, error = _kronrod15(f, lo, hi)
        heap.append((-error, lo, hi, value))
    heapq.heapify(heap)
    while True:
        total = math.fsum(item[3] for item in heap)
        if -math.fsum(item[0] for item in heap) <= rel_tol * abs(total):
            return total
        if len(heap) >= max_panels:
            raise ArithmeticError(f"no convergence to {rel_tol:g} in {max_panels} panels")
        _, lo, hi, _ = heapq.heappop(heap)
        mid = 0.5 * (lo + hi)
        for x0, x1 in ((lo, mid), (mid, hi)):
            value, error = _kronrod15(f, x0, x1)
            heapq.heappush(heap, (-error, x0, x1, value))


def _norm_between(x: float, w: float) -> float:
    """P(x < Z < x + w) for Z ~ N(0, 1), w >= 0, from the tails that are small (no
    cancellation of two numbers close to 1)."""
    if x > 0.0:
        return 0.5 * (math.erfc(x / _SQRT2) - math.erfc((x + w) / _SQRT2))
    return 0.5 * (math.erfc(-(x + w) / _SQRT2) - math.erfc(-x / _SQRT2))


#: The grid (sigma) on which :func:`range_below_probability` finds where its integrand lives.
_GRID = 0.25
#: Grid points whose integrand is below this fraction of the largest are left out.
_NEGLIGIBLE = 1e-30


def range_below_probability(w: float, n: int) -> float:
    """P(max - min of n i.i.d. N(0, 1) samples < w): the chance a live sensor looks flat.

    The integral over the minimum x of n phi(x) (Phi(x + w) - Phi(x))^(n - 1) on [-10, 10]
    (beyond, phi < 8e-23), by :func:`integrate_adaptive` to 1e-12 (checked against scipy's
    quad at a tolerance of 1e-13 in tests/redundancy/test_thresholds.py), on the cells of a
    0.25-sigma grid where the integrand is not negligible: it is log-concave, so unimodal,
    and those cells are contiguous; its peak (standard deviation 0.6 for 2 samples, 0.09
    for 501) lies next to the grid's largest value, inside them. Only those cells are
    integrated: a third of the work of the whole interval for the default 31 samples."""
    if not w > 0.0:
        return 0.0

    def density(x: float) -> float:
        return n * (_INV_SQRT_2PI * math.exp(-0.5 * x * x)) * _norm_between(x, w) ** (n - 1)

    cells = round(20.0 / _GRID)
    grid = [density(-10.0 + _GRID * i) for i in range(cells + 1)]
    peak = max(grid)
    if peak == 0.0:
        return 0.0  # below the smallest float everywhere
    kept = [i for i, g in enumerate(grid) if g > _NEGLIGIBLE * peak]
    lo, hi = max(kept[0] - 1, 0), min(kept[-1] + 1, cells)
    return integrate_adaptive(density, -10.0 + _GRID * lo, -10.0 + _GRID * hi, panels=hi - lo)


@functools.lru_cache(maxsize=32)
def flat_line_threshold(n: int, rate_per_hour: float, dt: float) -> float:
    """The widest range (in sigma) a window of ``n`` samples may have and still count as a flat
    line (stuck), such that a live sensor's noise looks that flat at most ``rate_per_hour``
    (every sample starts a window: the union bound over the sliding windows)."""
    p_target = rate_per_hour * dt / 3600.0
    lo, hi = 0.0, 6.0
    for _ in range(30):  # 6 / 2^30: far below an ADC step
        mid = 0.5 * (lo + hi)
        if range_below_probability(mid, n) > p_target:
            hi = mid
        else:
            lo = mid
    return lo


def samples_per_false_alarm(rate_per_hour: float, dt: float) -> float:
    """Samples between false alarms for a rate (per hour) at a sample period ``dt``."""
    return 3600.0 / (rate_per_hour * dt)


class RestCusum(Detector):
    """A reading at rest must stay at its own settled level (two-sided CUSUM)."""

    def __init__(self, sigma: float, n_ref: int, k: float, arl0: float) -> None:
        """``sigma``: the reading's noise std (noise and quantisation); ``n_ref``: samples that
        make the reference; ``k``: slack in sigma; ``arl0``: in-control run length (samples)
        of the two-sided test."""
        if n_ref < 2:
            raise ValueError("n_ref must be >= 2")
        self.sigma = sigma
        self.n_ref = n_ref
        self.k = k
        k_eff = k - 3.0 / math.sqrt(n_ref)
        if not k_eff > 0.0:
            raise ValueError("the reference is too short for this slack: raise n_ref or k")
        self.h = cusum_threshold(k_eff, 2.0 * arl0)  # two sides share the budget
        self.reference: float | None = None
        self.onset = 0.0
        #: When the reference was complete. A fault whose onset is this moment was there
        #: from the start of the rest: it began earlier (a drift that started in motion).
        self.ready_at = 0.0
        self.reset()

    def reset(self) -> None:
        self.reference = None
        self._sum = 0.0
        self._n = 0
        self._hi = self._lo = 0.0
        self._hi_zero = self._lo_zero = 0.0
        self._clean = True  # nothing to reset until the next sample at rest

    @property
    def ready(self) -> bool:
        return self.reference is not None

    def objection(self) -> None:
        """Another detector objects to this sample: a reference still being measured starts
        again (one measured from healthy samples is kept: the reading must come back to it)."""
        if self.reference is None:
            self._sum = 0.0
            self._n = 0

    def update(self, obs: Observation) -> Verdict:
        if not obs.at_rest:
            if not self._clean:  # in motion every period: reset once
                self.reset()
            return IDLE
        self._clean = False
        reference = self.reference
        if reference is None:
            self._sum += obs.value
            self._n += 1
            if self._n >= self.n_ref:
                self.reference = self._sum / self._n
                self._hi_zero = self._lo_zero = self.ready_at = obs.t
            return UNKNOWN
        z = (obs.value - reference) / self.sigma
        h, k = self.h, self.k
        cap = 2.0 * h  # bounded memory: back to OK within 2h/k samples of a recovery
        # min(cap, max(0.0, s)), written out (the same value, NaN and -0.0 included; two
        # builtin calls fewer per side, every period at rest)
        hi = self._hi + z - k
        hi = hi if hi > 0.0 else 0.0
        hi = hi if hi < cap else cap
        lo = self._lo - z - k
        lo = lo if lo > 0.0 else 0.0
        lo = lo if lo < cap else cap
        self._hi, self._lo = hi, lo
        if hi == 0.0:
            self._hi_zero = obs.t
        if lo == 0.0:
            self._lo_zero = obs.t
        if hi > h or lo > h:
            self.onset = self._hi_zero if hi > h else self._lo_zero
            return FAULT
        return OK


class _Ring:
    """The last ``size`` values, in a list used as a ring: a compiled build indexes a list
    natively, where a deque's methods it calls by name."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: list[float] = []
        self._pos = 0  # the next to overwrite: the oldest once full

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()
        self._pos = 0

    def push(self, value: float) -> float:
        """Append ``value``: the oldest value it displaced if the ring was full, else 0.0."""
        items, pos = self._items, self._pos
        old = 0.0
        if len(items) == self.size:
            old = items[pos]
            items[pos] = value
        else:
            items.append(value)
        self._pos = pos + 1 if pos + 1 < self.size else 0
        return old


class TwinAgreement(Detector):
    """The mean residual (reading - twin) over a window, within n_sigma of what the twin's
    error and the sensor's noise explain."""

    def __init__(self, sigma: float, window: int, n_sigma: float,
                 vouch_sigmas: float | None = None) -> None:
        """``n_sigma``: a larger mean residual is a FAULT; ``vouch_sigmas`` (default
        n_sigma): only a smaller one is positive evidence (OK); in between: UNKNOWN."""
        self.sigma = sigma
        self.window = window
        self.n_sigma = n_sigma
        self.vouch_sigmas = n_sigma if vouch_sigmas is None else vouch_sigmas
        #: After an offset fault of size b the sensor can only be vouched for by a twin that
        #: would still see it: twin_sigma <= b / vouch_sigmas (inf: no such fault).
        self.vouch_limit = math.inf
        self._r = _Ring(window)  # the window's residuals
        self._sum = 0.0
        self._small_since = 0.0
        self._last_sigma = math.inf
        self.onset = 0.0
        self.last_ratio = 0.0  # |mean residual| / its allowed std (for diagnostics)

    def reset(self) -> None:
        self._r.clear()
        self._sum = 0.0

    def forget(self) -> None:
        """The reference was re-anchored after the fact: drop the residuals against it."""
        self.reset()
        self._last_sigma = math.inf

    def update(self, obs: Observation) -> Verdict:
        twin_sigma = obs.twin_sigma
        if math.isinf(twin_sigma) or math.isnan(twin_sigma):  # (two C primitives, compiled)
            self.reset()
            self._small_since = obs.t
            return IDLE
        if twin_sigma < self._last_sigma:
            # The twin's error only grows between anchorings: a drop is a new anchoring, and
            # residuals from before it belong to the old twin.
            self.reset()
        self._last_sigma = twin_sigma
        r = obs.value - obs.twin
        window = self.window
        total = self._sum
        n = len(self._r)
        old = self._r.push(r)
        if n == window:
            total -= old  # the oldest
        total += r
        self._sum = total
        if n + 1 < window:
            return UNKNOWN
        mean = total / window
        # (math.pow: the same C pow() as ** 2, and a C call in a compiled build, where ** of
        # a float is a generic power on Python objects)
        allowed = math.sqrt(math.pow(twin_sigma, 2.0) + math.pow(self.sigma, 2.0) / window)
        ratio = self.last_ratio = abs(mean) / allowed
        n_sigma = self.n_sigma
        if ratio <= 0.5 * n_sigma:
            # Onset: the last time the residual was under half the threshold. A slow drift
            # began about then (it had half its bias at detection); a jump began right after.
            self._small_since = obs.t
        if ratio > n_sigma:
            self.onset = self._small_since
            return FAULT
        if ratio > self.vouch_sigmas or twin_sigma > self.vouch_limit:
            return UNKNOWN  # not proven faulty, not evidence of health either
        return OK


class _Slope:
    """Least-squares slope of the last ``n`` uniformly spaced samples, O(1) per sample.

    With samples r_i at indices i (restarted at 0 by :meth:`reset`), the slope over the last
    n is sum((i - c) r_i) / (dt sum((i - c)^2)), c the window's mean index: kept as the
    window's sums S0 = sum(r_i) and S1 = sum(i r_i), numerator S1 - c S0."""

    def __init__(self, n: int, dt: float) -> None:
        if n < 3:
            raise ValueError("a slope window needs >= 3 samples")
        self.n = n
        self._scale = 1.0 / (dt * n * (n * n - 1) / 12.0)
        #: Std of the slope (per unit noise std) for white noise: 1 / sqrt(dt^2 sum((i-c)^2)).
        self.noise_gain = math.sqrt(12.0 / (n * (n * n - 1))) / dt
        self._r = _Ring(n)
        self.reset()

    def reset(self) -> None:
        self._r.clear()
        self._i = -1
        self._s0 = self._s1 = 0.0

    def add(self, r: float) -> float | None:
        """Add a sample; the slope (per second) once the window is full, else None."""
        i = self._i = self._i + 1
        buf, n = self._r, self.n
        s0, s1 = self._s0, self._s1
        full = len(buf) == n
        old = buf.push(r)
        if full:  # the oldest left
            s0 -= old
            s1 -= (i - n) * old
        s0 += r
        s1 += i * r
        self._s0, self._s1 = s0, s1
        if not full and len(buf) < n:
            return None
        c = i - 0.5 * (n - 1)
        return (s1 - c * s0) * self._scale


class TwinRate(Detector):
    """The slope of the residual (reading - twin) in steady motion, within n_sigma of the
    twin's rate error (``Observation.twin_rate_sigma``, unit/s) and the slope's noise."""

    def __init__(self, sigma: float, windows: tuple[int, ...], dt: float, n_sigma: float
                 ) -> None:
        """``windows``: samples per slope window (each >= 3); ``sigma``: the reading's noise."""
        if not windows:
            raise ValueError("TwinRate needs at least one window")
        self.sigma = sigma
        self.dt = dt
        self.n_sigma = n_sigma
        self._slopes = tuple(_Slope(n, dt) for n in windows)
        self._clean = True
        self._since = 0.0  # start of the present run of comparable samples
        self.onset = 0.0
        self.last_ratio = 0.0

    def reset(self) -> None:
        for s in self._slopes:
            s.reset()
        self._clean = True  # nothing to reset until the next comparable sample

    def update(self, obs: Observation) -> Verdict:
        rate_sigma = obs.twin_rate_sigma
        if math.isinf(rate_sigma) or math.isnan(rate_sigma):  # (two C primitives, compiled)
            if not self._clean:  # every period at rest: reset once
                self.reset()
            self._since = obs.t
            return IDLE  # not in steady motion: no opinion
        self._clean = False
        r = obs.value - obs.twin
        verdict = IDLE  # until a window is full
        ratio = 0.0
        for s in self._slopes:
            slope = s.add(r)
            if slope is None:
                continue
            allowed = math.hypot(rate_sigma, self.sigma * s.noise_gain)
            z = abs(slope) / allowed
            if z > self.n_sigma and verdict != FAULT:
                # A drift that the slope sees began at the latest at the window's start
                # (rolling back from there also undoes what it fed).
                self.onset = max(self._since, obs.t - s.n * self.dt)
                verdict = FAULT
            elif verdict == IDLE:
                verdict = OK
            ratio = max(ratio, z)
        self.last_ratio = ratio
        return verdict


def _gamma_q(a: float, x: float) -> float:
    """Q(a, x) = Gamma(a, x) / Gamma(a), the upper regularised incomplete gamma function:
    the series of P = 1 - Q below x = a + 1, the continued fraction of Q (modified Lentz)
    above (Numerical Recipes 6.2), each to the last bits."""
    if x <= 0.0:
        return 1.0
    scale = math.exp(a * math.log(x) - x - math.lgamma(a))
    if x < a + 1.0:
        term = total = 1.0 / a
        ap = a
        while abs(term) > abs(total) * 1e-17:
            ap += 1.0
            term *= x / ap
            total += term
        return 1.0 - total * scale
    tiny = 1e-300
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = b + an / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        if abs(d * c - 1.0) < 1e-16:
            return scale * h
    raise ArithmeticError(f"no convergence of Q({a!r}, {x!r})")


@functools.lru_cache(maxsize=32)
def chi2_upper_quantile(p: float, nu: float) -> float:
    """The x with P(X > x) = p for X chi-square with ``nu`` (> 0, not necessarily whole)
    degrees of freedom (scipy.stats.chi2.isf): bisection on Q(nu / 2, x / 2) down to
    adjacent floats (checked against scipy in tests/redundancy/test_thresholds.py)."""
    if not 0.0 < p < 1.0 or not nu > 0.0:
        raise ValueError(f"chi-square quantile needs 0 < p < 1 and nu > 0 (got {p!r}, {nu!r})")
    a = 0.5 * nu
    lo, hi = 0.0, max(2.0 * nu, 2.0)
    while _gamma_q(a, 0.5 * hi) > p:
        lo, hi = hi, 2.0 * hi
    while True:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            return mid
        if _gamma_q(a, 0.5 * mid) > p:
            lo = mid
        else:
            hi = mid


class RoughnessDetector(Detector):
    """More noise than the sensor's own: the variance of the second difference, per block."""

    def __init__(self, sigma: float, block: int, false_alarm_prob: float, *,
                 on_residual: bool = False) -> None:
        """``block``: samples per block (>= 3); ``false_alarm_prob``: per block;
        ``on_residual``: test ``value - twin`` (when the twin follows every fast change of the
        true value, e.g. a torque from measured pressures) instead of the reading."""
        if block < 3:
            raise ValueError("block must be >= 3 samples")
        self.on_residual = on_residual
        self.sigma = sigma
        self.block = block
        nu = block / _MA2_INFLATION
        self.threshold = chi2_upper_quantile(false_alarm_prob, nu) / nu
        # The last three values, oldest first, and how many of them there are yet (plain
        # attributes: a compiled build reads them natively, a deque by calls).
        self._x0 = self._x1 = self._x2 = 0.0
        self._seen = 0
        self._sum = 0.0
        self._n = 0
        self._start = 0.0
        self._verdict = UNKNOWN
        self.onset = 0.0
        self.last_ratio = 0.0

    def reset(self) -> None:
        self._seen = 0
        self._sum = 0.0
        self._n = 0
        self._verdict = UNKNOWN

    def update(self, obs: Observation) -> Verdict:
        if not obs.steady:
            self.reset()
            return IDLE
        x0, x1 = self._x1, self._x2
        x2 = obs.value - obs.twin if self.on_residual else obs.value
        self._x0, self._x1, self._x2 = x0, x1, x2
        if self._seen < 3:
            self._seen += 1
            if self._seen < 3:
                return self._verdict
        d = x2 - 2.0 * x1 + x0
        n = self._n
        if n == 0:
            self._start = obs.t
        total = self._sum = self._sum + d * d
        n = self._n = n + 1
        if n >= self.block:
            # (math.pow: see TwinAgreement.update)
            self.last_ratio = total / n / (6.0 * math.pow(self.sigma, 2.0))
            self._verdict = FAULT if self.last_ratio > self.threshold else OK
            if self._verdict == FAULT:
                self.onset = self._start
            self._sum = 0.0
            self._n = 0
        return self._verdict
