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
    assert tw.speed * arm == pytest.approx(0.9 * tw.disp * 3000 * RPM / tw.area, rel=1e-6)
    assert tw.outputs().torque == pytest.approx(150 + 30 + tw.viscous * tw.speed)
    assert tw.dp * tw.area * arm == pytest.approx(180.0, rel=0.01)
    before = tw.x
    tw.step(PlantInput(blocking_open=False), 3000 * RPM, 0.01)
    assert tw.x == before  # blocked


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
