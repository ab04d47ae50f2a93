"""World: faults on every sensor it has, the plant changing under a running world."""

from __future__ import annotations

import dataclasses

import pytest

from sva.config.schema import RPM, ActuatorConfig
from sva.firmware.io import DriveCommand
from sva.profile import FaultKind, SensorId
from sva.world import SENSORS, World, sensor_key

OPEN = DriveCommand(omega_cmd=3000 * RPM, blocking_open=True)
IDLE = DriveCommand()


def test_sensor_names_cover_the_bus_ids_and_every_measurement() -> None:
    assert sensor_key(SensorId.TORQUE) == "torque" and sensor_key("P_A") == "p_a"
    assert sensor_key(1) == "position"  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="motor_speed"):
        sensor_key("flow")
    assert set(World().channels) == set(SENSORS)


@pytest.mark.parametrize(("sensor", "field", "value", "expected"), [
    ("p_a", "p_a", 40.0, 40.0),
    ("p_b", "p_b", 12.5, 12.5),
    ("p_spring", "p_spring", 300.0, 300.0),
    ("p_comp", "p_comp", 0.0, 0.0),
])
def test_a_pressure_sensor_can_stick(sensor: str, field: str, value: float,
                                     expected: float) -> None:
    w = World(ActuatorConfig(seed=4))
    w.inject_fault(sensor, FaultKind.STUCK, value)
    r = w.exchange(OPEN, 0.01)
    assert getattr(r, field) == pytest.approx(expected, abs=0.05)
    assert w.fault_injected(sensor)
    w.clear_fault(sensor)
    assert not w.fault_injected(sensor)
    assert getattr(w.exchange(OPEN, 0.01), field) != pytest.approx(expected, abs=0.05)


def test_pressure_zero_volt_reads_the_bottom_of_its_range() -> None:
    w = World(ActuatorConfig(seed=4))
    w.inject_fault("p_spring", FaultKind.ZERO_VOLT)
    assert w.exchange(IDLE, 0.01).p_spring == pytest.approx(0.0)


def test_motor_speed_faults_are_in_rpm() -> None:
    w = World(ActuatorConfig(seed=4))
    for _ in range(50):
        w.exchange(OPEN, 0.01)
    healthy = w.exchange(OPEN, 0.01).motor_speed
    w.inject_fault("motor_speed", FaultKind.BIAS, 100.0)
    biased = w.exchange(OPEN, 0.01).motor_speed
    assert biased - healthy == pytest.approx(100.0 * RPM, abs=10.0 * RPM)  # noise: 1 rpm
    w.inject_fault("motor_speed", FaultKind.ZERO_VOLT)
    assert w.exchange(OPEN, 0.01).motor_speed == 0.0
    w.inject_fault("motor_speed", FaultKind.FROZEN)
    frozen = w.exchange(OPEN, 0.01).motor_speed
    assert frozen == 0.0


def test_faults_on_other_sensors_leave_the_position_noise_as_it_was() -> None:
    # The stuck pressure draws no extra random number: the other readings are unchanged.
    a, b = World(ActuatorConfig(seed=9)), World(ActuatorConfig(seed=9))
    b.inject_fault("p_b", FaultKind.STUCK, 99.0)
    ra, rb = a.exchange(OPEN, 0.01), b.exchange(OPEN, 0.01)
    assert ra.position == rb.position and ra.torque == rb.torque and ra.p_a == rb.p_a
    assert ra.p_b != rb.p_b


def test_set_plant_keeps_the_state_and_changes_the_physics() -> None:
    w = World(ActuatorConfig(seed=2))
    for _ in range(100):
        w.exchange(OPEN, 0.01)
    before = w.plant
    truth = w.truth()
    pump = dataclasses.replace(w.model.params.pump, eta_ref=0.5)
    w.set_plant(dataclasses.replace(w.model.params, pump=pump))
    assert w.plant == before and w.truth() == truth  # nothing jumps
    assert w.model.g_leak == pytest.approx(pump.leak_conductance)
    assert w.config.plant.pump.eta_ref == 0.5


def test_a_broken_coupling_stops_the_valve_but_not_the_motor() -> None:
    w = World(ActuatorConfig(seed=2))
    params = w.model.params
    w.set_plant(dataclasses.replace(params, pump=dataclasses.replace(params.pump,
                                                                     coupled=False)))
    x0 = w.plant.x
    for _ in range(100):
        r = w.exchange(OPEN, 0.01)
    assert w.plant.x == x0 and r.motor_speed == pytest.approx(3000 * RPM, rel=0.01)
    assert r.p_a - r.p_comp < 1.0  # bar: no pressure built up


def test_a_kept_drive_command_and_a_fresh_equal_one_give_the_same_readings() -> None:
    """The world keeps the plant input while the firmware sends the same command object;
    a new command (equal or not) is taken as it comes."""
    kept, fresh = World(ActuatorConfig(seed=9)), World(ActuatorConfig(seed=9))
    schedule = [OPEN] * 150 + [IDLE] * 100 + [OPEN] * 50
    for drive in schedule:
        assert kept.exchange(drive, 0.01) == fresh.exchange(DriveCommand(*drive), 0.01)
    assert kept.plant == fresh.plant and kept.position > 5.0
    # a different command after a kept one is applied at once
    moved = kept.position
    for _ in range(20):
        kept.exchange(DriveCommand(omega_cmd=-3000 * RPM, blocking_open=True), 0.01)
    assert kept.position < moved
