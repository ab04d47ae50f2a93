"""Wear: process noise from a stated wear rate, step (sudden leak) detection, and trends.

Process noise from the wear rate
    The efficiency is a random-walk state (F = I).  If it may change by ``w`` (fraction) per
    stroke of its direction, a random walk whose variance grows by ``w**2`` per stroke has the
    right spread; over an observation window of ``T`` s of a stroke lasting ``T_s`` s::

        Q = w**2 * T / T_s        (random-walk variance grows linearly with time)

    With Q << R the filter's steady-state gain is about sqrt(Q/R) and it follows a ramp of
    ``w`` per stroke with a lag of about ``w * (1 - K) / (K * T_s / T)`` (a fraction of ``w``
    once K is not small): the stated wear rate sets how fast the estimate may move, and
    therefore its steady-state noise, sqrt(P) ~ (Q R)**0.25.

Step (sudden leak) detection
    A consistent filter's innovations are white with variance S.  A step in the efficiency
    shows as innovations of one sign far outside sqrt(S) for window after window, because the
    gain is small; a single bad window (the first of a stroke, a breakaway) does not repeat.
    The test: |y| > n * sqrt(S) for m consecutive windows, all of the same sign.  For Gaussian
    innovations one window exceeds with one sign with p = 1 - Phi(n) (n = 4: 3.2e-5), m = 2
    windows in a row with p**m ~ 1e-9: with ~10 windows per stroke and ~145 strokes an hour,
    about 1.5e-6 false alarms per hour, while a 5-point step (~10 sigma) is flagged on its 2nd
    window. A step in motion looks the same as a position sensor drifting, so it is learned
    only once the sensor has been vouched for at rest (accept_step: P inflated by y**2, the
    kept windows applied); a sensor found drifting rejects it (reject_step).

Trends
    Least-squares slope of the last N stroke-end estimates against the actuator's stroke
    count (openings and closings both count), per 100 strokes; the efficiency trend of a
    direction restarts after a step in it (the step is reported on its own).
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, TypedDict

from sva.profile import WearFlags

if TYPE_CHECKING:  # the estimators import this module
    from sva.twin.estimators import EfficiencyEstimator, FrictionEstimator


def wear_process_noise(wear_per_stroke: float, window: float, stroke_time: float) -> float:
    """Q (fraction^2) per observation window of ``window`` s: ``w**2 * T / T_s``."""
    return wear_per_stroke**2 * window / stroke_time


class StepTest:
    """|y| > n sqrt(S) for m consecutive windows of the same sign."""

    def __init__(self, sigmas: float, windows: int) -> None:
        self.sigmas = sigmas
        self.windows = windows
        self._run = 0
        self._sign = 0.0

    def check(self, y: float, s: float) -> bool:
        """Feed one innovation y with variance S; True when the step is confirmed."""
        sign = 1.0 if y > 0.0 else -1.0
        if y * y <= self.sigmas**2 * s:
            self._run = 0
            return False
        self._run = self._run + 1 if (self._run and sign == self._sign) else 1
        self._sign = sign
        if self._run >= self.windows:
            self._run = 0
            return True
        return False

    def reset(self) -> None:
        self._run = 0


class Trend:
    """Least-squares slope of the last ``n`` (stroke count, value) points, per 100 strokes."""

    def __init__(self, n: int) -> None:
        self.points: deque[tuple[float, float]] = deque(maxlen=n)
        self._slope: float | None = 0.0  # None: to compute (it is read every period)

    def add(self, stroke: float, value: float) -> None:
        self.points.append((stroke, value))
        self._slope = None

    def reset(self) -> None:
        self.points.clear()
        self._slope = 0.0

    @property
    def slope_per_100(self) -> float:
        """0 until three points span more than one stroke."""
        if self._slope is None:
            self._slope = self._fit()
        return self._slope

    def _fit(self) -> float:
        pts = self.points
        if len(pts) < 3:
            return 0.0
        mx = sum(p[0] for p in pts) / len(pts)
        my = sum(p[1] for p in pts) / len(pts)
        sxx = sum((p[0] - mx) ** 2 for p in pts)
        if sxx <= 0.0:
            return 0.0
        return 100.0 * sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx


class WearFields(TypedDict):
    """The :class:`sva.firmware.Status` fields published in 0x2201."""

    seat_torque: float
    seat_torque_var: float
    eta_open_trend: float
    eta_close_trend: float
    coulomb_trend: float
    strokes: int
    wear_flags: int
    open_steps: int
    close_steps: int
    last_open_step: float
    last_close_step: float


class WearMonitor:
    """The trends a maintenance engineer reads: efficiency (open, close) and Coulomb friction
    change per 100 strokes, from the estimates at the end of each stroke."""

    def __init__(self, n: int) -> None:
        self.eta = {"open": Trend(n), "close": Trend(n)}
        self.coulomb = Trend(n)
        self.strokes = 0  # completed strokes of either kind
        self._steps = {"open": 0, "close": 0}

    def end_stroke(self, kind: str, eta: float, steps: int, coulomb: float) -> None:
        """After the stroke's estimator updates: ``steps`` = the direction's step count."""
        self.strokes += 1
        trend = self.eta[kind]
        if steps != self._steps[kind]:  # a step is not wear: the trend restarts after it
            self._steps[kind] = steps
            trend.reset()
        trend.add(self.strokes, eta)
        self.coulomb.add(self.strokes, coulomb)

    def status_fields(self, eo: EfficiencyEstimator, ec: EfficiencyEstimator,
                      ef: FrictionEstimator) -> WearFields:
        """The Status fields of 0x2201, from the open, close and friction estimators."""
        flags = (WearFlags.OPEN_STEP if eo.step_active else 0) \
            | (WearFlags.CLOSE_STEP if ec.step_active else 0)
        return WearFields(
            seat_torque=ef.seat_torque, seat_torque_var=float(ef.filter.variance[2]),
            eta_open_trend=self.eta["open"].slope_per_100,
            eta_close_trend=self.eta["close"].slope_per_100,
            coulomb_trend=self.coulomb.slope_per_100, strokes=self.strokes,
            wear_flags=int(flags), open_steps=eo.steps, close_steps=ec.steps,
            last_open_step=eo.last_step, last_close_step=ec.last_step)
