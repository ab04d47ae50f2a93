"""Kalman-filter parameter estimation for the twin (paper section 6, eq. 5-13), with filterpy.

Parameters are random-walk states (eq. 7-8): F = I, process noise Q per update.

Volumetric efficiency (one filter for opening, one for closing; 1 state)
    The observation is eq. 11 integrated over an observation window of length T that tiles the
    stroke from its start to its end (windows of ``window`` s, the last one shorter)::

        eta_obs = 1 - (D * integral|omega| dt - A * |dx| - V_c) / (D * omega_ref * T)

    i.e. the leaked volume over the window referred to the pump's reference speed; V_c is the
    volume the twin's own model says went into compressing the oil (start of a stroke), so that
    the observation is consistent with the model it feeds.  At constant
    reference speed this is exactly eq. 11, A*dx/dt / (D*omega).  dx comes from the position
    sensor (so estimation freezes when that sensor is faulty), omega from the drive (always
    available).  Because the windows tile the whole stroke, the twin's integrated position over a
    stroke matches the plant's when the estimate equals the mean of the observations.  The
    observation variance R follows from the sensor's noise and quantisation over the window.

Load friction (3 states: Coulomb friction T_c, process torque T_p, seat friction T_s)
    Observation: the mean measured stem torque over a window of steady motion minus the viscous
    term, z = mean(T - c*omega_v), with H = [sign(omega_v), 1, sign(omega_v) * mean(s(theta))]
    where s(theta) is the seat-shape term (1 on a seat, 0 at the seat width; the model is
    linear in the states, so the window's mean of H is exact).  A window lies either in a seat
    zone (s > 0) or away from the seats (s = 0, the third column is 0).  Opening and closing
    away from the seats separate T_c from T_p; the creep into each seat at the end of every
    stroke (mean s of about 0.5) observes T_s: the four kinds of window give H of rank 3.

Each filter keeps its prior (after predict) and posterior (after update) and the last innovation
y and its variance S: what a fault detector or a master wants to see.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from sva.twin.wear import StepTest

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """One filter update: time, observation z, innovation y with variance S, posterior x, P."""

    t: float
    z: float
    y: float
    s: float
    x: tuple[float, ...]
    p_diag: tuple[float, ...]


class RandomWalkKF:
    """A filterpy KalmanFilter with F = I holding parameters as random-walk states.

    Shapes: x (n, 1), P (n, n), Q (n, n), H (1, n), R (1, 1); observations are scalar.
    """

    def __init__(self, x0: np.ndarray, p0: np.ndarray, q: np.ndarray, gate: float = 25.0) -> None:
        """``gate``: an observation whose innovation exceeds ``gate`` standard deviations
        (sqrt(S)) is rejected as an outlier and counted in :attr:`rejected`.  It is wide on
        purpose: the first window of a stroke (breakaway, compression) legitimately sits several
        sigma below the others, and the tiling of the stroke needs every window; the gate is
        there for physically impossible observations."""
        n = len(x0)
        self.kf = KalmanFilter(dim_x=n, dim_z=1)
        self.kf.x = np.asarray(x0, dtype=float).reshape(n, 1)
        self.kf.P = np.asarray(p0, dtype=float)
        self.kf.F = np.eye(n)
        self.kf.Q = np.asarray(q, dtype=float)
        # S is 1 x 1 (scalar observations): its inverse is its reciprocal, to the last bit the
        # LU inverse filterpy calls by default, at a third of the cost of a window's update.
        self.kf.inv = np.reciprocal
        self.history: list[EstimateRecord] = []
        self.frozen = False
        self.gate = gate
        self.rejected = 0
        #: (t, x, P, len(history)) before each recent update, for :meth:`rollback`.
        self._checkpoints: deque[tuple[float, np.ndarray, np.ndarray, int]] = deque(maxlen=64)
        self._cache()

    def _cache(self) -> None:
        # Plain floats: read every control period, changed only by an update.
        self.x = tuple(self.kf.x[:, 0].tolist())
        self.variance = tuple(self.kf.P.diagonal().tolist())

    def update(self, t: float, z: float, h: np.ndarray, r: float,
               innovation: tuple[float, float] | None = None) -> EstimateRecord | None:
        """Predict (eq. 9, P + Q) then update with observation z (eq. 10, 12, 13).

        ``innovation``: what :meth:`innovation` returned for the same (z, h, r) with nothing
        changed since (the step test asked first): the gate does not compute it again.
        Returns None (and changes nothing) if the innovation fails the gate."""
        kf = self.kf
        hm = np.asarray(h, dtype=float).reshape(1, -1)
        y, s = self.innovation(z, hm, r) if innovation is None else innovation
        if y * y > self.gate * self.gate * s:
            self.rejected += 1
            return None
        self._checkpoints.append((t, kf.x.copy(), kf.P.copy(), len(self.history)))
        kf.predict()
        kf.update(np.array([[z]]), R=np.array([[r]]), H=hm)
        self._cache()
        rec = EstimateRecord(t, z, float(kf.y[0, 0]), float(kf.S[0, 0]), self.x, self.variance)
        self.history.append(rec)
        return rec

    def innovation(self, z: float, h: np.ndarray, r: float) -> tuple[float, float]:
        """(y, S) that :meth:`update` would see for z, without changing anything:
        y = z - H x, S = H (P + Q) H^T + R (H shape (n,) or (1, n))."""
        kf = self.kf
        hm = np.asarray(h, dtype=float).reshape(1, -1)
        y = z - float((hm @ kf.x)[0, 0])
        return y, float((hm @ (kf.P + kf.Q) @ hm.T)[0, 0]) + r

    def inflate(self, var: float) -> None:
        """P += var * I: forget what the state was known to, so it re-converges quickly."""
        self.kf.P = self.kf.P + var * np.eye(len(self.x))
        self._cache()


    def rollback(self, after: float) -> int:
        """Undo every update made at a time later than ``after`` (its observation window held
        samples a fault detected later has tainted); returns how many were undone. Updates
        older than the kept checkpoints cannot be undone (64 windows back)."""
        undone = 0
        cps = self._checkpoints
        while cps and cps[-1][0] > after:
            _t, x, p, n = cps.pop()
            self.kf.x, self.kf.P = x, p
            del self.history[n:]
            undone += 1
        if undone:
            self._cache()
        return undone


class EfficiencyEstimator:
    """Open or close volumetric efficiency from windows that tile each stroke."""

    def __init__(self, eta0: float, var0: float, q: float, r_floor: float, *, window: float,
                 min_window: float, disp: float, area: float, omega_ref: float,
                 sigma_dx: float, gate: float = 25.0, step_test: StepTest | None = None,
                 zone: tuple[float, float] = (-math.inf, math.inf),
                 name: str = "eta", seat_window_var: float = 0.0) -> None:
        """Windows that start and end inside ``zone`` (piston positions, m), away from the
        seats, feed the filter with their measurement variance and the ``step_test``; the others
        with ``seat_window_var`` more (on a seat the leakage follows the seat friction's
        pressure, which the twin knows only as well as its seat estimate)."""
        self.filter = RandomWalkKF(np.array([eta0]), np.array([[var0]]), np.array([[q]]), gate)
        self.step_test = step_test
        self.zone = zone
        self.seat_window_var = seat_window_var
        self.name = name
        self.steps = 0  # steps (sudden changes) detected
        self.last_step = 0.0  # the innovation that confirmed the last one
        self.step_active = False  # set on detection, cleared after the next complete stroke
        self._step_in_stroke = False
        self.strokes = 0  # strokes finished with a healthy sensor (the filter saw them)
        #: A step seen but not yet learned: (t of its first window, y). A step in the
        #: efficiency and a position sensor drifting in motion look the same from one stroke;
        #: the firmware decides at rest (accept_step / reject_step). Until then the windows
        #: are kept (``_deferred``), not applied.
        self.pending_step: tuple[float, float] | None = None
        self._deferred: list[tuple[float, float, float]] = []
        self._window_starts: list[float] = []
        self.window = window
        self.min_window = min_window
        self.disp = disp
        self.area = area
        self.omega_ref = omega_ref
        self.r_floor = r_floor
        self.sigma_dx = sigma_dx  # m, std of a displacement measured from two sensor samples
        self._active = False
        self._t0 = 0.0
        self._x0 = 0.0
        self._swept = 0.0  # integral of |omega| dt
        self._a0 = 0.0
        self._l0 = 0.0

    @property
    def eta(self) -> float:
        return self.filter.x[0]

    @property
    def variance(self) -> float:
        return self.filter.variance[0]

    def observation(self, dx: float, swept: float, duration: float,
                    absorbed: float = 0.0) -> tuple[float, float]:
        """(eta_obs, R) for a window: piston travel dx (m), integral |omega| (rad), the time
        (s) the pump leaked as in steady running (the twin's ``leak_time`` over the window; the
        window's length where the leakage did not change), and the volume (m^3) the twin
        absorbed in compression."""
        ref = self.disp * self.omega_ref * max(duration, 1e-6)
        z = 1.0 - (self.disp * swept - self.area * abs(dx) - absorbed) / ref
        r = max((self.area * self.sigma_dx / ref) ** 2, self.r_floor)
        return z, r

    def begin(self, t: float, x: float, absorbed: float = 0.0, leak_time: float | None = None
              ) -> None:
        self._active = True
        self._t0, self._x0, self._swept, self._a0 = t, x, 0.0, absorbed
        self._l0 = t if leak_time is None else leak_time

    def abort(self) -> None:
        self._active = False

    def sample(self, t: float, x: float, omega: float, dt: float, healthy: bool,
               absorbed: float = 0.0, leak_time: float | None = None) -> None:
        """Called every control period while in the causal state (S10 for open, S9 for close).

        ``absorbed`` is the twin's cumulative compression volume (m^3)."""
        if not healthy:
            self._active = False
            self.filter.frozen = True
            return
        self.filter.frozen = False
        if not self._active:
            self.begin(t, x, absorbed, leak_time)
            return
        self._swept += abs(omega) * dt
        if t - self._t0 >= self.window - 1e-9:
            self._close(t, x, absorbed, leak_time)
            self.begin(t, x, absorbed, leak_time)

    def rollback(self, after: float) -> int:
        """Undo the updates after ``after`` and drop the window being collected."""
        self._active = False
        return self.filter.rollback(after)

    @property
    def trained(self) -> bool:
        """The estimate has converged on at least one whole stroke and is not re-converging
        after a step: the twin's rate in this direction is as good as its variance says
        (within the first stroke the estimate still moves by several per cent)."""
        return self.strokes > 0 and not self.step_active and self.pending_step is None

    def finish(self, t: float, x: float, healthy: bool, absorbed: float = 0.0,
               leak_time: float | None = None) -> None:
        """The stroke ended at (t, x): use the tail window if long enough."""
        if healthy:
            self.strokes += 1
        if self._active and healthy and t - self._t0 >= self.min_window:
            self._close(t, x, absorbed, leak_time)
        self._active = False
        # A step stays flagged for the rest of its stroke and the whole next one (re-converging).
        if self.step_active and not self._step_in_stroke:
            self.step_active = False
        self._step_in_stroke = False

    def _close(self, t: float, x: float, absorbed: float, leak_time: float | None) -> None:
        leaked_for = (t if leak_time is None else leak_time) - self._l0
        z, r = self.observation(x - self._x0, self._swept, leaked_for, absorbed - self._a0)
        h = np.array([1.0])
        if self.pending_step is not None:
            self._deferred.append((t, z, r))
            return
        self._window_starts = [*self._window_starts[-7:], self._t0]
        lo, hi = self.zone
        in_zone = lo <= self._x0 <= hi and lo <= x <= hi
        if not in_zone:
            r += self.seat_window_var
        innovation = None
        if self.step_test is not None and in_zone:
            innovation = y, s = self.filter.innovation(z, h, r)
            if self.step_test.check(y, s):
                self.steps += 1
                self.last_step = y
                self.step_active = self._step_in_stroke = True
                # The step test's windows in a row: the change began with the first of them.
                first = self._window_starts[-self.step_test.windows] \
                    if len(self._window_starts) >= self.step_test.windows else self._t0
                self.pending_step = (first, y)
                self._deferred = [(t, z, r)]
                log.warning("t=%.2f %s step detected: innovation %+.4f (%.1f sigma): a leak, "
                            "or the position sensor drifting (decided at rest)", t, self.name,
                            y, abs(y) / math.sqrt(s))
                return
        self.filter.update(t, z, h, r, innovation)

    def accept_step(self) -> int:
        """The plant changed (the position sensor was vouched for at rest): learn the step
        from the kept windows, with P inflated by y^2 so that they re-converge the filter."""
        if self.pending_step is None:
            return 0
        _, y = self.pending_step
        self.pending_step = None
        self.filter.inflate(y * y)
        kept, self._deferred = self._deferred, []
        for t, z, r in kept:
            self.filter.update(t, z, np.array([1.0]), r)
        log.warning("%s step learned from %d window(s): now %.4f", self.name, len(kept),
                    self.eta)
        return len(kept)

    def reject_step(self) -> None:
        """The position sensor was at fault: forget the step and its windows."""
        if self.pending_step is not None:
            self.steps -= 1
            self.step_active = False
        self.pending_step = None
        self._deferred = []


class FrictionEstimator:
    """Coulomb friction and process torque of the valve load from the torque sensor."""

    def __init__(self, coulomb0: float, process0: float, var0: float, q: float,
                 r_floor: float, *, window: float, sigma_torque: float,
                 gate: float = 25.0, seat0: float = 0.0) -> None:
        """States x = [T_c, T_p, T_s] (Nm), shape (3, 1); P0 = var0 * I, Q = q * I (3, 3)."""
        self.filter = RandomWalkKF(np.array([coulomb0, process0, seat0]), np.eye(3) * var0,
                                   np.eye(3) * q, gate)
        self.window = window
        self.r_floor = r_floor
        self.sigma = sigma_torque
        self._sum = 0.0
        self._prox = 0.0  # sum of the seat-shape term over the window
        self._n = 0
        self._t0 = 0.0
        self._sign = 0.0
        self._seat = False  # the window lies in a seat zone

    @property
    def coulomb(self) -> float:
        return self.filter.x[0]

    @property
    def process_torque(self) -> float:
        return self.filter.x[1]

    @property
    def seat_torque(self) -> float:
        """Extra running friction on a seat, Nm (T_s)."""
        return self.filter.x[2]

    def reset_window(self) -> None:
        self._n = 0
        self._sum = 0.0
        self._prox = 0.0

    def rollback(self, after: float) -> int:
        """Undo the updates after ``after`` and drop the window being collected."""
        self.reset_window()
        return self.filter.rollback(after)

    def sample(self, t: float, torque: float, direction: float, viscous_torque: float,
               healthy: bool, valid: bool, proximity: float = 0.0) -> None:
        """Accumulate a sample of (measured torque - viscous term) while moving steadily;
        ``proximity``: the seat-shape term s(theta) at the sample (0 away from the seats)."""
        if not healthy:
            self.filter.frozen = True
            self.reset_window()
            return
        self.filter.frozen = False
        seat = proximity > 0.0
        if not valid or direction == 0.0 or (self._n and (direction != self._sign
                                                          or seat != self._seat)):
            self.reset_window()
            if not valid or direction == 0.0:
                return
        if self._n == 0:
            self._t0, self._sign, self._seat = t, direction, seat
        self._sum += torque - viscous_torque
        self._prox += proximity
        self._n += 1
        if t - self._t0 >= self.window - 1e-9:
            z = self._sum / self._n
            r = max(self.sigma**2 / self._n, self.r_floor)
            h = np.array([self._sign, 1.0, self._sign * self._prox / self._n])
            self.filter.update(t, z, h, r)
            self.reset_window()


def displacement_sigma(sensor_noise_deg: float, quantum_deg: float, arm: float) -> float:
    """Std (m) of a piston displacement measured as the difference of two sensor samples."""
    var = sensor_noise_deg**2 + quantum_deg**2 / 12.0
    return math.sqrt(2.0 * var) * math.radians(1.0) * arm
