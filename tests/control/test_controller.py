"""Position controller: profile, creep, ramp, end-of-stroke."""

from __future__ import annotations

import pytest

from sva.config.schema import RPM, ControllerParams
from sva.control.controller import PositionController
from sva.profile import State


def test_profile_full_speed_far_creep_near() -> None:
    p = ControllerParams()
    c = PositionController(p)
    assert c.profile(60.0) == pytest.approx(p.max_speed_rpm * RPM)
    assert c.profile(-60.0) == pytest.approx(-p.max_speed_rpm * RPM)
    assert c.profile(0.5) == pytest.approx(p.creep_speed_rpm * RPM)
    assert abs(c.profile(3.0)) < p.max_speed_rpm * RPM


def test_ramp_limit_and_end_of_stroke() -> None:
    p = ControllerParams()
    c = PositionController(p)
    c.start_stroke(90.0, 0.0)
    out = c.update(State.S10_OPENING, 90.0, 0.0)
    assert out.drive.blocking_open and not out.reached
    assert out.drive.omega_cmd == pytest.approx(p.accel_rpm_per_s * RPM * p.period)
    done = c.update(State.S10_OPENING, 90.0, 89.8)
    assert done.reached and not done.drive.blocking_open and done.drive.omega_cmd == 0.0
    overshoot = PositionController(p)
    overshoot.start_stroke(90.0, 0.0)
    assert overshoot.update(State.S10_OPENING, 90.0, 91.0).reached


@pytest.mark.parametrize(("state", "blocking", "solenoid", "preload", "powered"), [
    (State.S1_OFF, False, False, False, False),
    (State.S2_INITIALISING, False, False, False, True),
    (State.S3_PRELOADING, False, True, True, True),
    (State.S4_CLOSED, False, True, False, True),
    (State.S6_HOLDING, False, True, False, True),
    (State.S7_ESD, False, False, False, True),
    (State.S8_SAFE, False, False, False, True),
    (State.S11_FAULT, False, True, False, True),
])
def test_valve_block_outputs_per_state(state, blocking, solenoid, preload, powered) -> None:
    u = PositionController(ControllerParams()).update(state, 0.0, 0.0).drive
    assert (u.blocking_open, u.solenoid_energised, u.preload, u.powered) == (
        blocking, solenoid, preload, powered)
