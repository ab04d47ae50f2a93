"""Position controller: speed profile, end-of-stroke detection, valve-block outputs per state.

The motor speed command comes from the position error (feedback = the redundancy manager's
position: the sensor while healthy, the twin once the sensor is declared faulty): full speed far
from the target, a linear slow-down inside ``slow_zone_deg``, never below the creep speed (the
pump's leakage would stall the valve) and with a ramp limit.  The stroke ends when the error falls
inside ``eos_tolerance_deg`` or changes sign.
"""

from __future__ import annotations

from typing import NamedTuple

from sva.config.schema import RPM, ControllerParams
from sva.firmware.io import DriveCommand
from sva.profile import State

S = State

_HOLD = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=True)
_RELEASED = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=False)
_OFF = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=False, powered=False)
# The states as module constants: update() runs every period, and an enum member looked up
# on its class costs ~75 ns in CPython 3.11.
_STROKES = (S.S9_CLOSING, S.S10_OPENING)
_RELEASING = (S.S2_INITIALISING, S.S7_ESD, S.S8_SAFE)
_PRELOADING, _OFF_STATE = S.S3_PRELOADING, S.S1_OFF


class ControlOutput(NamedTuple):
    drive: DriveCommand
    reached: bool  # end of stroke detected this period


class PositionController:
    """Stateful only in the ramp of the speed command."""

    def __init__(self, params: ControllerParams, max_speed_rpm: float | None = None) -> None:
        self.params = params
        self.max_speed = (max_speed_rpm or params.max_speed_rpm) * RPM
        self.creep = params.creep_speed_rpm * RPM
        self.ramp = params.accel_rpm_per_s * RPM * params.period
        self.command = 0.0  # rad/s, last speed command
        self._start_sign = 0.0

    def set_max_speed(self, rpm: float) -> None:
        self.max_speed = rpm * RPM
        self.creep = min(self.params.creep_speed_rpm, rpm) * RPM

    def start_stroke(self, target: float, position: float) -> None:
        self._start_sign = 1.0 if target > position else -1.0

    def profile(self, error_deg: float) -> float:
        """Unramped speed command (rad/s) for a position error in degrees."""
        p = self.params
        mag = self.max_speed * min(1.0, abs(error_deg) / p.slow_zone_deg)
        mag = max(mag, self.creep)
        return mag if error_deg > 0.0 else -mag

    def update(self, state: State, target: float, position: float) -> ControlOutput:
        """One control period: the plant input for ``state`` and whether the stroke ended."""
        p = self.params
        if state in _STROKES:
            error = target - position
            reached = abs(error) <= p.eos_tolerance_deg or error * self._start_sign < 0.0
            if reached:
                self.command = 0.0
                return ControlOutput(_HOLD, True)
            want = self.profile(error)
            step = max(-self.ramp, min(self.ramp, want - self.command))
            self.command += step
            # (omega_cmd, blocking_open) positional: every period of a stroke, and a
            # NamedTuple's keyword constructor costs several times more.
            return ControlOutput(DriveCommand(self.command, True), False)
        self.command = 0.0
        if state == _PRELOADING:
            return ControlOutput(DriveCommand(omega_cmd=p.preload_speed_rpm * RPM, preload=True),
                                 False)
        if state in _RELEASING:
            return ControlOutput(_RELEASED, False)
        if state == _OFF_STATE:
            return ControlOutput(_OFF, False)
        return ControlOutput(_HOLD, False)
