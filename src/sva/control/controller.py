"""Position controller: speed profile, end-of-stroke detection, valve-block outputs per state.

The motor speed command comes from the position error (feedback = the redundancy manager's
position: the sensor while healthy, the twin once the sensor is declared faulty): full speed far
from the target, a linear slow-down inside ``slow_zone_deg``, never below the creep speed (the
pump's leakage would stall the valve) and with a ramp limit.  The stroke ends when the error falls
inside ``eos_tolerance_deg`` or changes sign.
"""

from __future__ import annotations

from typing import Final, NamedTuple

from sva.config.schema import RPM, ControllerParams
from sva.firmware.io import DriveCommand
from sva.profile import State

S = State

_HOLD: Final = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=True)
_RELEASED: Final = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=False)
_OFF: Final = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=False,
                           powered=False)
# The states as module constants: update() runs every period, and an enum member looked up
# on its class costs ~75 ns in CPython 3.11 (Final: a compiled build keeps them in C statics,
# not in the module's dict).
# (sets: a compiled build tests a tuple's members one by one with ==, a set by its hash)
_STROKES: Final = frozenset({S.S9_CLOSING, S.S10_OPENING})
_RELEASING: Final = frozenset({S.S2_INITIALISING, S.S7_ESD, S.S8_SAFE})
_PRELOADING: Final = S.S3_PRELOADING
_OFF_STATE: Final = S.S1_OFF


class ControlOutput(NamedTuple):
    drive: DriveCommand
    reached: bool  # end of stroke detected this period


# The outputs that do not depend on the period, built once (immutable; a NamedTuple's own
# constructor is a Python function, an interpreted call even from compiled code).
_HELD: Final = ControlOutput(_HOLD, False)
_ENDED: Final = ControlOutput(_HOLD, True)
_RELEASED_OUT: Final = ControlOutput(_RELEASED, False)
_OFF_OUT: Final = ControlOutput(_OFF, False)


class PositionController:
    """Stateful only in the ramp of the speed command."""

    def __init__(self, params: ControllerParams, max_speed_rpm: float | None = None) -> None:
        self.params = params  # (and its values read every period, see the setter)
        self.max_speed = (max_speed_rpm or params.max_speed_rpm) * RPM
        self.creep = params.creep_speed_rpm * RPM
        self.ramp = params.accel_rpm_per_s * RPM * params.period
        self.command = 0.0  # rad/s, last speed command
        self._start_sign = 0.0

    @property
    def params(self) -> ControllerParams:
        return self._params

    @params.setter
    def params(self, params: ControllerParams) -> None:
        # The values update() reads every period as plain attributes (a compiled build reads
        # those directly; the configuration's dataclass stays Python): set with the params,
        # so a live settings change (Firmware.update_settings) reaches them.
        self._params = params
        self._eos_tolerance = params.eos_tolerance_deg
        self._slow_zone = params.slow_zone_deg
        self._preload = ControlOutput(
            DriveCommand(omega_cmd=params.preload_speed_rpm * RPM, preload=True), False)

    def set_max_speed(self, rpm: float) -> None:
        self.max_speed = rpm * RPM
        self.creep = min(self.params.creep_speed_rpm, rpm) * RPM

    def start_stroke(self, target: float, position: float) -> None:
        self._start_sign = 1.0 if target > position else -1.0

    def profile(self, error_deg: float) -> float:
        """Unramped speed command (rad/s) for a position error in degrees."""
        mag = self.max_speed * min(1.0, abs(error_deg) / self._slow_zone)
        mag = max(mag, self.creep)
        return mag if error_deg > 0.0 else -mag

    def update(self, state: State, target: float, position: float) -> ControlOutput:
        """One control period: the plant input for ``state`` and whether the stroke ended."""
        if state in _STROKES:
            error = target - position
            reached = abs(error) <= self._eos_tolerance or error * self._start_sign < 0.0
            if reached:
                self.command = 0.0
                return _ENDED
            want = self.profile(error)
            step = max(-self.ramp, min(self.ramp, want - self.command))
            self.command += step
            # Every period of a stroke: the tuples' own constructor, with the fields in order
            # (omega_cmd, blocking_open, then DriveCommand's defaults).
            drive = tuple.__new__(DriveCommand, (self.command, True, True, False, True))
            return tuple.__new__(ControlOutput, (drive, False))
        self.command = 0.0
        if state == _PRELOADING:
            return self._preload
        if state in _RELEASING:
            return _RELEASED_OUT
        if state == _OFF_STATE:
            return _OFF_OUT
        return _HELD
