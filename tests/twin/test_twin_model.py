"""Digital twin modules: pump, cylinder compliance, load, ESD."""

from __future__ import annotations

import math

import pytest

from sva.config.schema import RPM, PlantParams, TwinParams
from sva.plant.model import PlantInput
from sva.twin.model import DigitalTwin


def test_pump_leakage_form() -> None:
    tw = DigitalTwin(PlantParams(), TwinParams(eta_open_init=0.9, eta_close_init=0.8))
    w = 3000 * RPM
    assert tw.pump_flow(w) == pytest.approx(0.9 * tw.disp * w)
    assert tw.pump_flow(-w) == pytest.approx(-0.8 * tw.disp * w)
    # at half speed the same leakage is a larger fraction: efficiency rises with speed
    assert tw.pump_flow(w / 2) == pytest.approx(tw.disp * w / 2 - 0.1 * tw.disp * w)
    assert tw.pump_flow(0.05 * w) == 0.0  # below the leakage, nothing moves


def test_compresses_before_moving_then_moves_at_pump_flow() -> None:
    tw = DigitalTwin(PlantParams(), TwinParams(eta_open_init=0.9, coulomb_init=150.0,
                                               process_torque_init=30.0))
    tw.anchor(10.0)
    u = PlantInput(omega_cmd=3000 * RPM, blocking_open=True)
    tw.step(u, 3000 * RPM, 0.01)
    assert tw.speed == 0.0 and tw.dp > 0.0  # still pressurising
    for _ in range(100):
        tw.step(u, 3000 * RPM, 0.01)
    arm = tw.kin.arm(tw.x)
    # (the running pressure carries the twin's viscous term too: 1e-5 more leakage)
    assert tw.speed * arm == pytest.approx(0.9 * tw.disp * 3000 * RPM / tw.area, rel=1e-4)
    assert tw.outputs().torque == pytest.approx(150 + 30 + tw.viscous * tw.speed)
    assert tw.dp * tw.area * arm == pytest.approx(180.0, rel=0.01)
    before = tw.x
    tw.step(PlantInput(blocking_open=False), 3000 * RPM, 0.01)
    assert tw.x == before  # blocked


def test_leakage_follows_the_pressure_across_the_pump() -> None:
    tw = DigitalTwin(PlantParams(), TwinParams(eta_open_init=0.9, eta_close_init=0.9,
                                               coulomb_init=150.0, process_torque_init=30.0))
    tw.anchor(45.0)
    w = 3000 * RPM
    run_open = (150.0 + 30.0) / (tw.area * tw.arm_ref)  # Pa, what opening needs
    tw.p_a, tw.p_b = run_open, 0.0
    assert tw.leak_ratio(w) == pytest.approx(1.0)  # steady running: eta as estimated
    tw.p_a, tw.p_b = 0.5 * run_open, 0.0
    assert tw.leak_ratio(w) == pytest.approx(0.5)  # still compressing: less leakage
    # a close starting from the pressure that held the valve open: the leak helps it
    ratio = tw.leak_ratio(-w)
    assert ratio < 0.0
    assert -tw.pump_flow(-w, ratio) > 0.9 * tw.disp * w
    # on a seat the running pressure is higher, and so is the leakage
    tw.p_a, tw.p_b = 1.5 * run_open, 0.0
    assert tw.pump_flow(w, tw.leak_ratio(w)) < tw.pump_flow(w)


def test_esd_spring_closes_the_twin() -> None:
    tw = DigitalTwin(PlantParams(), TwinParams(coulomb_init=150.0, process_torque_init=30.0))
    tw.anchor(90.0)
    tw.set_spring(True)
    t = 0.0
    while tw.angle_deg > 0.0 and t < 20.0:
        tw.step(PlantInput(solenoid_energised=False), 0.0, 0.01)
        t += 0.01
    assert 1.0 < t < 10.0
    for _ in range(200):
        tw.step(PlantInput(solenoid_energised=False), 0.0, 0.01)
    assert math.isclose(tw.angle_deg, -1.0, abs_tol=0.05)  # on the closing stop


def _seat_twin() -> DigitalTwin:
    # design seat factor 0.5 of a 150 Nm Coulomb friction: 75 Nm more on a seat
    return DigitalTwin(PlantParams(), TwinParams(eta_open_init=0.9, coulomb_init=150.0,
                                                 process_torque_init=30.0))


def test_seat_friction_fades_over_the_seat_width_and_is_the_plants_law() -> None:
    from sva.plant.load import running_friction as plant_running

    tw = _seat_twin()
    load = PlantParams().load
    assert tw.seat_torque == pytest.approx(75.0)
    for deg in (0.0, 1.0, 2.5, 4.9, 5.0, 45.0, 87.0, 90.0):
        th = math.radians(deg)
        assert tw.running_friction(th) == pytest.approx(plant_running(th, load), rel=1e-12)
    assert tw.running_friction(math.radians(2.5)) == pytest.approx(150.0 + 37.5)


def test_opening_into_the_seat_traps_the_seat_friction() -> None:
    tw = _seat_twin()
    tw.anchor(80.0)
    u = PlantInput(omega_cmd=3000 * RPM, blocking_open=True)
    while tw.angle_deg < 89.5:
        tw.step(u, 3000 * RPM, 0.01)
    prox = 1.0 - (90.0 - tw.angle_deg) / 5.0
    tw.step(PlantInput(blocking_open=False), 0.0, 0.01)  # the pump stops: blocked at rest
    at_rest = tw.outputs().torque
    # within the last step's rise of the seat friction (0.1 deg at full speed: 1.5 Nm)
    assert at_rest == pytest.approx(150.0 + 75.0 * prox + 30.0, abs=3.0)  # ~250 Nm, not 180


def test_breakaway_after_a_dwell_needs_more_pressure_than_running() -> None:
    tw = _seat_twin()
    tw.anchor(45.0)
    for _ in range(300):  # 3 s at rest: static friction aged to (almost) the full 1.3x
        tw.step(PlantInput(blocking_open=False), 0.0, 0.01)
    u = PlantInput(omega_cmd=3000 * RPM, blocking_open=True)
    peak = 0.0
    for _ in range(100):
        tw.step(u, 3000 * RPM, 0.01)
        peak = max(peak, tw.dp * tw.area * tw.kin.arm(tw.x))
    assert peak == pytest.approx(1.3 * 150.0 + 30.0, rel=0.02)  # broke away at 225 Nm
    running = tw.dp * tw.area * tw.kin.arm(tw.x)
    assert running == pytest.approx(180.0, rel=0.01)  # the excess went into motion
    assert tw.rest == 0.0
