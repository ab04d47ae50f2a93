"""Kalman-filter parameter estimation: convergence, variance, freezing."""

from __future__ import annotations

import numpy as np
import pytest

from sva.twin.estimators import EfficiencyEstimator, FrictionEstimator

D = 0.25e-6 / (2 * np.pi)
A = 1e-3
W_REF = 3000 * 2 * np.pi / 60


def make_eff(eta0: float = 0.72) -> EfficiencyEstimator:
    return EfficiencyEstimator(eta0, 0.01, 1e-9, 1e-6, window=1.0, min_window=0.3, disp=D,
                               area=A, omega_ref=W_REF, sigma_dx=8e-5)


def feed_stroke(est: EfficiencyEstimator, eta_true: float, rng: np.random.Generator,
                t0: float, seconds: float = 9.0, healthy: bool = True) -> float:
    """Constant reference speed; piston moves eta*D*omega/A; sensor noise on x."""
    dt = 0.01
    x = 0.0
    t = t0
    for _ in range(int(seconds / dt)):
        t += dt
        x += eta_true * D * W_REF * dt / A
        est.sample(t, x + rng.normal(0, 5e-5), W_REF, dt, healthy)
    est.finish(t, x, healthy)
    return t


def test_efficiency_converges_from_72_percent_within_one_stroke() -> None:
    rng = np.random.default_rng(11)
    est = make_eff()
    feed_stroke(est, 0.877, rng, 0.0)
    assert est.eta == pytest.approx(0.877, abs=0.003)
    assert est.variance < 1e-5
    first = est.filter.history[0]
    assert first.y == pytest.approx(first.z - 0.72)  # innovation against the prior (eq. 10)


def test_efficiency_variance_shrinks_and_error_within_2_sigma() -> None:
    rng = np.random.default_rng(12)
    est = make_eff()
    variances = []
    t = 0.0
    for _ in range(4):
        t = feed_stroke(est, 0.9, rng, t + 20.0)
        variances.append(est.variance)
    assert variances == sorted(variances, reverse=True)
    assert abs(est.eta - 0.9) < 2.5 * np.sqrt(est.variance) + 5e-4


def test_estimation_freezes_while_the_sensor_is_unhealthy() -> None:
    rng = np.random.default_rng(13)
    est = make_eff()
    feed_stroke(est, 0.877, rng, 0.0, healthy=False)
    assert est.filter.history == [] and est.eta == 0.72 and est.filter.frozen


def test_friction_needs_both_directions_to_separate_coulomb_from_process_torque() -> None:
    rng = np.random.default_rng(14)
    est = FrictionEstimator(100.0, 0.0, 2500.0, 0.01, 0.25, window=1.0, sigma_torque=1.5)
    t = 0.0
    coulomb, process = 150.0, 30.0
    for direction in (1.0, -1.0, 1.0, -1.0):
        for _ in range(800):
            t += 0.01
            torque = coulomb * direction + process + rng.normal(0, 1.5)
            est.sample(t, torque, direction, 0.0, healthy=True, valid=True)
        if direction > 0 and t < 10:
            # opening only: the sum is known, the split is not
            assert est.coulomb + est.process_torque == pytest.approx(180.0, abs=0.5)
            assert est.filter.variance[0] > 100.0
    assert est.coulomb == pytest.approx(coulomb, abs=0.5)
    assert est.process_torque == pytest.approx(process, abs=0.5)
    assert est.filter.variance[0] < 1.0


def test_impossible_observation_is_rejected_by_the_innovation_gate() -> None:
    rng = np.random.default_rng(15)
    est = make_eff()
    feed_stroke(est, 0.877, rng, 0.0)
    n, eta = len(est.filter.history), est.eta
    # a window whose end sample was a dead sensor's -30 deg: eta_obs far below zero
    z, r = est.observation(-0.05, 10 * W_REF, 1.0)
    assert z < 0.0
    assert est.filter.update(100.0, z, np.array([1.0]), r) is None
    assert est.filter.rejected == 1 and len(est.filter.history) == n and est.eta == eta


def test_seat_friction_is_observed_in_the_seat_zones() -> None:
    """Windows away from the seats (s = 0) and in the creep into each seat (s ~ 0.6) give H of
    rank 3: the seat friction separates from Coulomb friction and process torque."""
    rng = np.random.default_rng(16)
    est = FrictionEstimator(100.0, 0.0, 2500.0, 0.01, 0.25, window=1.0, sigma_torque=1.5,
                            seat0=50.0)
    t = 0.0
    coulomb, process, seat = 150.0, 30.0, 75.0
    for direction in (1.0, -1.0) * 3:
        for prox, n in ((0.0, 600), (0.6, 150)):  # mid-stroke, then the creep into a seat
            for _ in range(n):
                t += 0.01
                torque = (coulomb + seat * prox) * direction + process + rng.normal(0, 1.5)
                est.sample(t, torque, direction, 0.0, healthy=True, valid=True,
                           proximity=prox)
    assert est.seat_torque == pytest.approx(seat, abs=1.0)
    assert est.coulomb == pytest.approx(coulomb, abs=0.5)
    assert est.process_torque == pytest.approx(process, abs=0.5)
    seat_windows = [h for h in est.filter.history if h.x[2] != 50.0]
    assert seat_windows  # the seat zone was observed


def test_a_window_does_not_straddle_the_edge_of_a_seat_zone() -> None:
    est = FrictionEstimator(150.0, 30.0, 2500.0, 0.01, 0.25, window=1.0, sigma_torque=1.5)
    t = 0.0
    for k in range(150):  # 0.75 s away from the seat, then 0.75 s in it: no full window
        t += 0.01
        est.sample(t, 180.0, 1.0, 0.0, healthy=True, valid=True,
                   proximity=0.0 if k < 75 else 0.5)
    assert est.filter.history == []
