"""The linearly implicit integrator: accuracy against a 100x finer step, stability, passivity."""

from __future__ import annotations

import math

import pytest

from sva.config.schema import RPM, CylinderParams, LoadParams, PlantParams
from sva.plant.model import PlantInput, PlantModel, step


def trajectory(m: PlantModel, dt: float, seconds: float, sample: float = 0.1):
    s = m.initial_state(5.0)
    out = []
    n = round(seconds / dt)
    every = round(sample / dt)
    for k in range(1, n + 1):
        omega = 3000 * RPM if s.t < 6.0 else -3000 * RPM
        s = step(s, PlantInput(omega_cmd=omega, blocking_open=True), m, dt)
        if k % every == 0:
            out.append((math.degrees(m.kin.angle(s.x)), m.outputs(s).p_a))
    return out


def test_control_step_matches_fine_reference() -> None:
    m = PlantModel(PlantParams())
    coarse = trajectory(m, 0.005, 9.0)
    fine = trajectory(m, 0.00005, 9.0)
    angle_err = max(abs(a[0] - b[0]) for a, b in zip(coarse, fine, strict=True))
    p_err = max(abs(a[1] - b[1]) for a, b in zip(coarse[10:], fine[10:], strict=True))
    assert angle_err < 0.1  # deg (0.1 % of the travel), over a stroke and a reversal
    assert p_err < 1.5e5  # Pa, away from the start transient
    # first-order convergence: halving the step roughly halves the error
    half = trajectory(m, 0.0025, 9.0)
    half_err = max(abs(a[0] - b[0]) for a, b in zip(half, fine, strict=True))
    assert half_err < 0.7 * angle_err


def test_stable_at_steps_far_beyond_the_explicit_limit() -> None:
    # Hydraulic natural frequency ~1000 rad/s: explicit Euler diverges above ~2 ms.
    m = PlantModel(PlantParams())
    s = m.initial_state(45.0)
    for _ in range(200):
        s = step(s, PlantInput(omega_cmd=3000 * RPM, blocking_open=True), m, 0.02)
    o = m.outputs(s)
    assert math.isfinite(o.p_a) and m.p_cav - 1.0 <= o.p_a <= m.p_relief + 1.0
    assert 0.0 <= s.x <= m.stroke


@pytest.mark.parametrize("dt", [0.0001, 0.005, 0.02])
def test_unforced_system_never_gains_energy(dt: float) -> None:
    # Blocked cylinder with a pressure imbalance, no friction: the piston oscillates and the
    # discrete energy must decay monotonically (implicit Euler is dissipative, never active).
    params = PlantParams(load=LoadParams(coulomb=0.0, viscous=0.0, process_torque=0.0),
                         cylinder=CylinderParams(viscous=0.0))
    m = PlantModel(params)
    s = m.initial_state(45.0, dp=20e5)
    oil0 = m.total_oil(s)
    e_prev = m.energy(s)
    u = PlantInput(blocking_open=False)
    for _ in range(int(0.2 / dt)):
        s = step(s, u, m, dt)
        e = m.energy(s)
        assert e <= e_prev * (1 + 1e-9) + 1e-12
        e_prev = e
    assert m.total_oil(s) == pytest.approx(oil0, abs=1e-15)
    assert e_prev < m.energy(m.initial_state(45.0, dp=20e5))
