"""Plant-side effects a scenario can inject: per-direction pump leakage, a broken coupling."""

from __future__ import annotations

import pytest

from sva.config.schema import RPM, LoadParams, PlantParams, PumpParams
from sva.plant.model import PlantInput, PlantModel, PlantState, step


def run(m: PlantModel, s: PlantState, u: PlantInput, seconds: float, dt: float = 0.005
        ) -> PlantState:
    for _ in range(round(seconds / dt)):
        s = step(s, u, m, dt)
    return s


def steady_speed(pump: PumpParams, direction: float) -> float:
    m = PlantModel(PlantParams(pump=pump, load=LoadParams(seat_factor=0.0)))
    s = m.initial_state(20.0 if direction > 0 else 70.0)
    return run(m, s, PlantInput(omega_cmd=direction * 3000 * RPM, blocking_open=True), 2.0).v


def test_closing_leakage_of_its_own_slows_only_the_closing_stroke() -> None:
    same = PumpParams()
    worn = PumpParams(eta_ref_close=0.75)
    assert worn.leak_conductance_close > same.leak_conductance_close == same.leak_conductance
    assert steady_speed(worn, 1.0) == steady_speed(same, 1.0)  # opening: bit for bit
    assert abs(steady_speed(worn, -1.0)) < 0.95 * abs(steady_speed(same, -1.0))


def test_closing_leakage_conserves_oil() -> None:
    m = PlantModel(PlantParams(pump=PumpParams(eta_ref_close=0.6)))
    s0 = m.initial_state(60.0)
    s = run(m, s0, PlantInput(omega_cmd=-3000 * RPM, blocking_open=True), 2.0)
    assert s.x < s0.x
    assert m.total_oil(s) == pytest.approx(m.total_oil(s0), abs=1e-15)


def test_broken_coupling_moves_no_oil_while_the_motor_turns() -> None:
    m = PlantModel(PlantParams(pump=PumpParams(coupled=False)))
    healthy = PlantModel(PlantParams())
    s0 = m.initial_state(30.0)
    u = PlantInput(omega_cmd=3000 * RPM, blocking_open=True)
    s = run(m, s0, u, 2.0)
    h = run(healthy, s0, u, 2.0)
    assert s.omega == pytest.approx(3000 * RPM, rel=1e-3)  # the motor spins up unloaded
    assert s.x == s0.x and s.displaced == 0.0
    assert h.x > s0.x + 0.01
    assert abs(s.current) < 0.2 * abs(h.current)  # no pressure to push against
    assert m.total_oil(s) == pytest.approx(m.total_oil(s0), abs=1e-15)


def test_closing_efficiency_must_be_a_fraction() -> None:
    with pytest.raises(ValueError, match="eta_ref_close"):
        PumpParams(eta_ref_close=1.2)
