"""The firmware on its own: boot finds the valve where it is, a reset leaves the valve, the
supervision's events are typed."""

from __future__ import annotations

import pytest

from sva.config.schema import ActuatorConfig
from sva.control.fsm import Event, GuardContext, StateMachine
from sva.firmware import DriveCommand, Firmware, Readings
from sva.profile import Command, FaultKind, Refusal, Source, State
from sva.sim.actuator import Actuator
from sva.world import World


def world_at(angle: float, *, preloaded: bool = True, seed: int = 3) -> World:
    w = World(ActuatorConfig(seed=seed))
    w.plant = w.model.initial_state(angle, preloaded=preloaded)
    return w


@pytest.mark.parametrize(("angle", "preloaded", "state"), [
    (0.0, True, State.S4_CLOSED),
    (90.0, True, State.S5_OPEN),
    (45.0, True, State.S6_HOLDING),
    (0.0, False, State.S1_OFF),
    (45.0, False, State.S1_OFF),
])
def test_boot_state_follows_the_valve(angle: float, preloaded: bool, state: State) -> None:
    w = world_at(angle, preloaded=preloaded)
    fw = Firmware(w.config)
    status = fw.boot(w.read())
    assert status.state == state == fw.state
    assert fw.twin.anchored and fw.twin.angle_deg == pytest.approx(angle, abs=0.2)
    if state == State.S6_HOLDING:
        assert fw.target == pytest.approx(angle, abs=0.2)  # holds where it is
    assert fw.drive.omega_cmd == 0.0 and not fw.drive.blocking_open


def test_boot_with_a_dead_position_sensor_has_no_position_source() -> None:
    w = world_at(45.0)
    w.inject_fault("position", FaultKind.ZERO_VOLT)
    fw = Firmware(w.config)
    fw.boot(w.read())
    assert fw.state == State.S6_HOLDING and not fw.twin.anchored
    for _ in range(5):  # the range detector debounces
        fw.step(w.exchange(fw.drive, fw.dt), fw.dt)
    assert fw.channels["position"].faulty
    assert fw.check_command(Command.OPEN) == Refusal.NO_POSITION_SOURCE
    assert fw.check_command(Command.ESD) == Refusal.NONE  # the spring still closes it


def test_reset_mid_stroke_leaves_the_valve_and_reboots_consistently() -> None:
    a = Actuator(ActuatorConfig(seed=11))
    a.command(Command.OPEN)
    while a.feedback() < 45.0:
        a.step()
    before = a.status.position
    old = a.firmware
    a.reset_firmware()
    assert a.firmware is not old and a.state == State.S6_HOLDING
    noise = 6 * a.config.sensors.position.noise_std + 0.01
    assert a.status.position == pytest.approx(before, abs=noise)
    assert a.truth.position == pytest.approx(before, abs=noise)
    for _ in range(300):
        a.step()
    assert a.state == State.S6_HOLDING
    assert abs(a.truth.position - before) < 1.5  # coasts to a stop, never back to 0 deg
    assert a.command(Command.OPEN) == Refusal.NONE
    while a.state == State.S10_OPENING:
        a.step()
    assert a.state == State.S5_OPEN and a.truth.position == pytest.approx(90.0, abs=1.0)


def test_reset_with_the_sensor_failed_reports_no_position_source() -> None:
    a = Actuator(ActuatorConfig(seed=12))
    a.inject_fault("position", FaultKind.ZERO_VOLT)
    for _ in range(10):
        a.step()
    assert a.status.position_source == Source.TWIN
    a.reset_firmware()
    for _ in range(10):
        a.step()
    assert a.check_command(Command.OPEN) == Refusal.NO_POSITION_SOURCE
    assert a.truth.position == pytest.approx(0.0, abs=0.1)


def test_step_before_boot_boots() -> None:
    w = World()
    fw = Firmware(w.config)
    drive, status = fw.step(w.read(), fw.dt)
    assert fw.booted and status.state == State.S4_CLOSED and isinstance(drive, DriveCommand)


def test_firmware_sees_only_its_readings() -> None:
    # Same readings, same outputs: nothing else reaches the firmware.
    r = Readings(t=0.0, position=0.02, torque=0.5, p_a=200.0, p_b=200.0, p_spring=400.0,
                 p_comp=200.0, motor_speed=0.0, motor_current=0.0, oil_temperature=4.0)
    a, b = Firmware(), Firmware()
    assert a.boot(r) == b.boot(r)
    assert a.step(r._replace(t=0.01), 0.01) == b.step(r._replace(t=0.01), 0.01)


def test_unknown_fsm_event_is_an_error() -> None:
    fsm = StateMachine(State.S10_OPENING)
    ctx = GuardContext(position=90.0, target=90.0, open_target=90.0, close_target=0.0,
                       position_source_ok=True, preloaded=True, eos_tolerance=0.3)
    with pytest.raises(TypeError, match="not an FSM event"):
        fsm.event("open_reached", ctx, 1.0)  # type: ignore[arg-type]
    assert fsm.state == State.S10_OPENING
    assert fsm.event(Event.OPEN_REACHED, ctx, 1.0) is not None
    assert fsm.state == State.S5_OPEN
    assert fsm.event(Event.PRELOADED, ctx, 2.0) is None  # inapplicable here: nothing happens


def test_a_stall_on_the_stop_is_published_with_the_stop_position() -> None:
    # The position sensor fails early in the very first stroke: the untrained twin closes
    # slower than the valve, which stalls on the closed stop while the twin is still short.
    from sva.profile import FaultKind

    a = Actuator(ActuatorConfig(seed=7))
    a.command(Command.OPEN)
    while a.t < 2.0:
        a.step()
    a.inject_fault("position", FaultKind.ZERO_VOLT)
    while a.state != State.S5_OPEN:
        a.step()
    a.command(Command.CLOSE)
    while a.state == State.S9_CLOSING:
        a.step()
    # the period that ended the stroke already publishes the stop, not the twin's old value
    assert a.state == State.S4_CLOSED
    assert a.status.state == State.S4_CLOSED
    assert a.status.position == pytest.approx(-1.0)
