"""The actuator loop: fault latency per kind, substitution, recovery, mid-stroke failure."""

from __future__ import annotations

import pytest

from sva.config.schema import ActuatorConfig, DetectorParams, TwinParams
from sva.profile import Command, FaultKind, Source, State
from sva.redundancy.detectors import Verdict
from sva.sim.actuator import Actuator


def run_until(a: Actuator, cond, seconds: float) -> None:
    end = a.t + seconds
    while not cond(a):
        assert a.t < end
        a.step()


def trained(seed: int) -> Actuator:
    """An actuator after one open/close cycle: the twin's parameters have converged."""
    a = Actuator(ActuatorConfig(seed=seed))
    a.command(Command.OPEN)
    run_until(a, lambda a: a.state == State.S5_OPEN, 20.0)
    a.command(Command.CLOSE)
    run_until(a, lambda a: a.state == State.S4_CLOSED, 20.0)
    return a


def settle_open_stroke(a: Actuator, seconds: float) -> None:
    a.command(Command.OPEN)
    end = a.t + seconds
    while a.t < end:
        a.step()


# The detectors that may catch each fault first: a jump to a stuck value is also a step the
# roughness test sees, and it disagrees with the twin; a position reading that jumps or stops
# in steady motion has the wrong slope too.
@pytest.mark.parametrize(("sensor", "kind", "value", "limit", "detector"), [
    ("position", FaultKind.ZERO_VOLT, 0.0, 0.05, {"range", "noise", "twin", "rate"}),
    ("position", FaultKind.STUCK, 30.0, 0.35, {"stuck", "noise", "twin", "rate"}),
    ("position", FaultKind.FROZEN, 0.0, 0.35, {"stuck", "twin", "rate"}),
    ("torque", FaultKind.ZERO_VOLT, 0.0, 0.05, {"range", "noise", "twin"}),
    ("torque", FaultKind.FROZEN, 0.0, 0.35, {"stuck", "twin"}),
])
def test_fault_during_a_stroke_is_detected_and_substituted(sensor, kind, value, limit,
                                                           detector) -> None:
    a = trained(5)
    settle_open_stroke(a, 4.0)
    assert a.state == State.S10_OPENING
    t0 = a.t
    a.inject_fault(sensor, kind, value)
    run_until(a, lambda a: a.firmware.channels[sensor].faulty, 1.0)
    (event,) = [e for e in a.redundancy_events() if e.kind == "fault" and e.t >= t0]
    assert event.t - t0 <= limit and detector & set(event.detectors), event
    snap = a.status
    src = snap.position_source if sensor == "position" else snap.torque_source
    assert src == Source.TWIN
    run_until(a, lambda a: a.state == State.S5_OPEN, 20.0)
    assert abs(a.truth.position - 90.0) < 1.0  # stroke completed on the twin


def test_sensor_recovers_after_the_configured_healthy_time() -> None:
    a = Actuator(ActuatorConfig(seed=6, detector=DetectorParams(recovery_time=2.0)))
    a.inject_fault("position", FaultKind.ZERO_VOLT)
    run_until(a, lambda a: a.firmware.channels["position"].faulty, 1.0)
    a.clear_fault("position")
    t_clear = a.t
    run_until(a, lambda a: not a.firmware.channels["position"].faulty, 5.0)
    # recovery_time of positive evidence, which begins once every tripped detector vouches
    # again (the rest CUSUM forgets a fault within 2h/k samples, about 0.3 s)
    assert 2.0 <= a.t - t_clear <= 2.5
    assert a.status.position_source == Source.SENSOR
    assert [e.kind for e in a.redundancy_events()] == ["fault", "recovered"]


def test_check_command_has_no_side_effects() -> None:
    a = Actuator()
    assert a.check_command(Command.OPEN) == 0
    assert a.state == State.S4_CLOSED and a.transitions == []
    assert a.check_command(Command.PRELOAD) != 0
    assert a.check_command(99) != 0


def test_same_seed_same_run() -> None:
    def run(seed: int) -> tuple[float, float]:
        a = Actuator(ActuatorConfig(seed=seed))
        settle_open_stroke(a, 5.0)
        return a.status.position_sensor, a.status.eta_open

    assert run(9) == run(9)
    assert run(9) != run(10)


def test_untrained_twin_stalls_on_the_stop_and_is_re_anchored() -> None:
    # Fault early in the very first stroke: the close efficiency was never estimated (72 %),
    # so the plant reaches the closed stop well before the twin says so.
    a = Actuator(ActuatorConfig(seed=7))
    a.command(Command.OPEN)
    run_until(a, lambda a: a.t >= 2.0, 3.0)
    a.inject_fault("position", FaultKind.ZERO_VOLT)
    run_until(a, lambda a: a.state == State.S5_OPEN, 20.0)
    a.command(Command.CLOSE)
    run_until(a, lambda a: a.state != State.S9_CLOSING, 30.0)
    assert a.state == State.S4_CLOSED
    assert a.status.position_twin == pytest.approx(-1.0)  # on the closed stop
    assert a.truth.position == pytest.approx(-1.0, abs=0.01)
    assert not a.firmware.channels["torque"].faulty  # the stall torque is not a torque-sensor fault


def test_stall_in_mid_travel_is_a_jam() -> None:
    from sva.config.schema import LoadParams, PlantParams

    a = Actuator(ActuatorConfig(plant=PlantParams(load=LoadParams(coulomb=1500.0))))
    a.command(Command.OPEN)
    run_until(a, lambda a: a.state != State.S10_OPENING, 5.0)
    assert a.state == State.S11_FAULT
    assert a.transitions[-1][1].tid == 18


def test_jam_near_the_end_is_a_jam_not_a_sensor_fault() -> None:
    from sva.config.schema import LoadParams

    a = Actuator(ActuatorConfig(seed=8))
    a.command(Command.OPEN)
    run_until(a, lambda a: a.feedback() > 30.0, 10.0)
    # the valve starts to jam: friction rises steeply over its last 15 deg (stall near 80)
    a.world.model.load = LoadParams(seat_factor=20.0, seat_width_deg=15.0)
    run_until(a, lambda a: a.state != State.S10_OPENING, 30.0)
    assert a.state == State.S11_FAULT
    assert 70.0 < a.truth.position < 89.0
    assert not a.firmware.channels["position"].faulty  # the healthy sensor is not blamed
    assert a.redundancy_events() == []


def test_open_while_opening_is_accepted_and_goto_retargets() -> None:
    a = Actuator()
    a.command(Command.OPEN)
    run_until(a, lambda a: a.feedback() > 10.0, 5.0)
    assert a.command(Command.OPEN) == 0  # a retried command is not an error
    assert a.command(Command.GOTO, 40.0) == 0
    run_until(a, lambda a: a.state != State.S10_OPENING, 10.0)
    assert a.state == State.S6_HOLDING and abs(a.truth.position - 40.0) < 1.0


def test_twin_is_trusted_for_a_bounded_number_of_open_loop_strokes() -> None:
    from sva.config.schema import TwinParams

    a = Actuator(ActuatorConfig(twin=TwinParams(max_open_loop_strokes=2)))
    a.inject_fault("position", FaultKind.ZERO_VOLT)
    run_until(a, lambda a: a.firmware.channels["position"].faulty, 1.0)
    assert a.command(Command.OPEN) == 0
    run_until(a, lambda a: a.state == State.S5_OPEN, 20.0)
    assert a.command(Command.CLOSE) == 0
    run_until(a, lambda a: a.state == State.S4_CLOSED, 20.0)
    assert a.command(Command.OPEN) == 5  # Refusal.NO_POSITION_SOURCE
    a.clear_fault("position")
    run_until(a, lambda a: not a.firmware.channels["position"].faulty, 10.0)
    run_until(a, lambda a: a.firmware.open_loop_strokes == 0, 2.0)  # re-anchored at rest
    assert a.command(Command.OPEN) == 0


def test_a_drift_in_steady_motion_is_caught_by_the_residual_slope() -> None:
    a = trained(8)
    settle_open_stroke(a, 3.0)  # 3 s into the opening stroke: steady motion, mid-travel
    assert a.state == State.S10_OPENING
    t0 = a.t
    a.inject_fault("position", FaultKind.DRIFT, 1.0)  # deg/s
    run_until(a, lambda a: a.firmware.channels["position"].faulty, 2.0)
    (event,) = [e for e in a.redundancy_events() if e.kind == "fault" and e.t >= t0]
    assert "rate" in event.detectors
    assert (event.t - t0) * 1.0 < 0.5  # the bias at detection, deg (target: 1.5)
    assert a.status.position_source == Source.TWIN
    run_until(a, lambda a: a.state == State.S5_OPEN, 20.0)
    assert abs(a.truth.position - 90.0) < 1.0  # the stroke ended on the twin
    # at rest the reading keeps drifting: a sensor fault, not a plant change
    run_until(a, lambda a: a.firmware.trust.suspect_onset is None, 5.0)
    assert a.firmware.channels["position"].faulty and not a.firmware.trust.plant_changes


def test_the_slope_test_waits_for_a_trained_twin() -> None:
    # The twin starts 16 points off in efficiency: in its first stroke it is several per cent
    # wrong in rate, which its variance does not show. The slope test has no opinion then.
    a = Actuator(ActuatorConfig(seed=4, twin=TwinParams(eta_open_init=0.72,
                                                        eta_close_init=0.72)))
    a.command(Command.OPEN)
    verdicts = set()
    while a.state != State.S5_OPEN:
        assert a.t < 20.0
        a.step()
        verdicts.add(a.firmware.channels["position"].verdicts.get("rate"))
    assert verdicts == {Verdict.IDLE}
    assert not a.redundancy_events()
    assert a.firmware.est_open.trained and not a.firmware.est_close.trained


def test_a_slow_drift_from_early_in_a_stroke_is_caught_before_the_stroke_ends() -> None:
    # 0.2 deg/s from 1.5 s into the opening: at the end of the stroke it would be ~1.5 deg;
    # the slope test sees it in motion (its floor: 5 sigma of 0.25 % of the speed).
    a = trained(9)
    settle_open_stroke(a, 1.5)
    t0 = a.t
    a.inject_fault("position", FaultKind.DRIFT, 0.2)
    run_until(a, lambda a: a.firmware.channels["position"].faulty, 8.0)
    assert a.state == State.S10_OPENING  # still in motion
    (event,) = [e for e in a.redundancy_events() if e.kind == "fault" and e.t >= t0]
    assert "rate" in event.detectors and (event.t - t0) * 0.2 < 1.0
