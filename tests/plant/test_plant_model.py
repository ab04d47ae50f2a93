"""Plant physics: steady state, stops, spring, ESD, oil conservation, passivity."""

from __future__ import annotations

import math

import pytest

from sva.config.schema import RPM, LoadParams, PlantParams, PumpParams
from sva.plant.load import breakaway_friction, running_friction, steady_torque
from sva.plant.model import PlantInput, PlantModel, step


def run(m: PlantModel, s, u: PlantInput, seconds: float, dt: float = 0.005):
    for _ in range(round(seconds / dt)):
        s = step(s, u, m, dt)
    return s


@pytest.mark.parametrize("rpm", [1500.0, 3000.0])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_steady_cylinder_speed_is_eta_d_omega_over_a(rpm: float, direction: float) -> None:
    m = PlantModel(PlantParams(load=LoadParams(seat_factor=0.0)))
    start = 20.0 if direction > 0 else 70.0
    s = m.initial_state(start)
    u = PlantInput(omega_cmd=direction * rpm * RPM, blocking_open=True)
    s = run(m, s, u, 2.0)
    o = m.outputs(s)
    dp = o.p_a - o.p_b
    omega = s.omega
    eta = 1.0 - m.g_leak * abs(dp) / (m.disp * abs(omega))
    expected = direction * eta * m.disp * abs(omega) / m.area
    # Residual: the oil's density change between suction and delivery (dp/beta ~ 0.2 %).
    assert s.v == pytest.approx(expected, rel=3e-3)
    # and the pressure carries the load: A*dp*arm = coulomb + process torque (+ viscous)
    torque = steady_torque(o.angle, o.speed, m.load)
    assert o.stem_torque == pytest.approx(torque, rel=0.02)


def test_efficiency_falls_with_pressure_and_rises_with_speed() -> None:
    p = PumpParams()
    d, g = p.displacement, p.leak_conductance
    eta = lambda dp, rpm: 1 - g * dp / (d * rpm * RPM)  # noqa: E731
    assert eta(p.dp_ref_bar * 1e5, p.speed_ref_rpm) == pytest.approx(p.eta_ref)
    assert eta(40e5, 3000) < eta(20e5, 3000)
    assert eta(30e5, 1500) < eta(30e5, 3000)


def test_blocked_cylinder_holds_and_conserves_oil() -> None:
    m = PlantModel(PlantParams())
    s0 = m.initial_state(45.0, dp=10e5)
    s = run(m, s0, PlantInput(omega_cmd=3000 * RPM, blocking_open=False), 3.0)
    assert s.x == s0.x  # hydraulic lock: the pump turns but is not connected
    assert m.total_oil(s) == pytest.approx(m.total_oil(s0), abs=1e-15)


def test_end_stops_limit_travel_and_relief_caps_pressure() -> None:
    m = PlantModel(PlantParams())
    s = m.initial_state(85.0)
    s = run(m, s, PlantInput(omega_cmd=3000 * RPM, blocking_open=True), 4.0)
    assert s.x == pytest.approx(m.stroke)
    o = m.outputs(s)
    assert math.degrees(o.angle) == pytest.approx(91.0)
    assert o.p_a <= m.p_relief + 1.0


def test_breakaway_and_running_friction() -> None:
    load = LoadParams()
    mid = math.radians(45.0)
    seat = math.radians(0.5)
    assert running_friction(mid, load) == pytest.approx(load.coulomb)
    assert running_friction(seat, load) > load.coulomb * 1.4
    assert breakaway_friction(mid, 100.0, load) == pytest.approx(load.coulomb * 1.3)
    assert breakaway_friction(mid, 0.0, load) == pytest.approx(load.coulomb)


def test_preload_then_esd_closes_the_valve_in_a_few_seconds() -> None:
    m = PlantModel(PlantParams())
    s = m.initial_state(0.0, preloaded=False)
    assert m.outputs(s).spring_position == 0.0
    s = run(m, s, PlantInput(omega_cmd=3000 * RPM, preload=True), 20.0)
    assert m.outputs(s).p_s >= m.preloaded_pressure
    # open the valve with the pump, then release the solenoid
    s = run(m, s, PlantInput(omega_cmd=3000 * RPM, blocking_open=True), 12.0)
    assert math.degrees(m.outputs(s).angle) > 85.0
    t0 = s.t
    u = PlantInput(solenoid_energised=False)
    while math.degrees(m.outputs(s).angle) > 0.0 and s.t - t0 < 20.0:
        s = step(s, u, m, 0.005)
    closing_time = s.t - t0
    assert 1.0 < closing_time < 10.0
    s = run(m, s, u, 2.0)
    assert math.degrees(m.outputs(s).angle) == pytest.approx(-1.0, abs=0.05)  # on its stop


def test_oil_is_conserved_through_every_mode() -> None:
    m = PlantModel(PlantParams())
    s = m.initial_state(0.0, preloaded=False)
    oil0 = m.total_oil(s)
    for u, seconds in [
        (PlantInput(omega_cmd=3000 * RPM, preload=True), 15.0),
        (PlantInput(omega_cmd=3000 * RPM, blocking_open=True), 5.0),
        (PlantInput(omega_cmd=-2000 * RPM, blocking_open=True), 2.0),
        (PlantInput(), 1.0),
        (PlantInput(solenoid_energised=False), 6.0),
    ]:
        s = run(m, s, u, seconds)
        assert m.total_oil(s) == pytest.approx(oil0, abs=1e-14)
    assert s.m_comp != 0.0  # the compensator did exchange oil


def test_invalid_plant_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="eta_ref"):
        PumpParams(eta_ref=1.5)
    with pytest.raises(ValueError, match="breakaway_ratio"):
        LoadParams(breakaway_ratio=0.5)
