"""The events the firmware raises for its state machine, from its readings and the controller.

Stateful only in what "for a while" needs: the recent feedback (at rest?) and the time a stall
began. The firmware applies the side effects of a stall on the end stop (re-anchoring the twin)
itself; this module only decides.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from enum import Enum
from typing import Final

from sva.config.schema import BAR, ActuatorConfig
from sva.control.fsm import Event
from sva.firmware.io import Readings
from sva.profile import State

S = State
# Sets: a compiled build tests a tuple's members one by one with ==, a set by its hash.
STROKE_STATES: Final = frozenset({S.S9_CLOSING, S.S10_OPENING})
REST_STATES: Final = frozenset({S.S4_CLOSED, S.S5_OPEN, S.S6_HOLDING, S.S8_SAFE, S.S11_FAULT})
# rest_events() runs every period at rest: its states as constants (an enum member looked up
# on its class costs ~75 ns in CPython 3.11).
# (Final: a compiled build keeps them in C statics, not in the module's dict.)
_INITIALISING: Final = S.S2_INITIALISING
_PRELOADING: Final = S.S3_PRELOADING
_ESD: Final = S.S7_ESD
#: No events (most periods at rest): one empty tuple, not a new list every period.
_NO_EVENTS: Final[tuple[Event, ...]] = ()


class Stall(Enum):
    """What a stall during a stroke means."""

    NONE = 0
    ON_STOP = 1  # stalled on the mechanical stop ahead: the end of the stroke
    JAMMED = 2  # stalled in mid-travel


class Supervisor:
    """Decides init, preload, end-of-stroke, stall, timeout and ESD events."""

    def __init__(self, config: ActuatorConfig) -> None:
        self.config = config  # (and its values read every period, see the setter)
        self._recent: deque[float] = deque(maxlen=config.controller.settle_samples)
        self._stall_since: float | None = None

    @property
    def config(self) -> ActuatorConfig:
        return self._config

    @config.setter
    def config(self, config: ActuatorConfig) -> None:
        # The values read every period as plain attributes (a compiled build reads those
        # directly; the configuration's dataclasses stay Python), set with the configuration
        # (Firmware.update_settings replaces it).
        self._config = config
        c = config.controller
        self._closed_limit = c.close_target_deg + c.closed_tolerance_deg
        self._stall_dp, self._stall_time = c.stall_dp_bar, c.stall_time

    def record(self, feedback: float) -> None:
        """The feedback of a completed control period (for :meth:`settled`)."""
        self._recent.append(feedback)

    def settled(self) -> bool:
        """The feedback has stayed inside the settle band for the settle window."""
        r = self._recent
        return len(r) == r.maxlen and max(r) - min(r) <= self.config.controller.settle_band_deg

    def start_stroke(self) -> None:
        self._stall_since = None

    def stalled(self, t: float, r: Readings) -> bool:
        """|p_A - p_B| (measured) above the stall limit for ``stall_time``."""
        if abs(r.p_a - r.p_b) < self._stall_dp:
            self._stall_since = None
            return False
        if self._stall_since is None:
            self._stall_since = t
        return t - self._stall_since >= self._stall_time

    def stall_kind(self, state: State, feedback: float, position_faulty: bool) -> Stall:
        """On the stop ahead (within the stall zone) or jammed."""
        c = self.config.controller
        kin = self.config.plant.kinematics
        stop = kin.angle_max_deg if state == S.S10_OPENING else kin.angle_min_deg
        # A healthy sensor knows where the valve is; the twin only roughly.
        zone = c.stall_zone_deg if position_faulty else c.stall_zone_healthy_deg
        return Stall.ON_STOP if abs(stop - feedback) <= zone else Stall.JAMMED

    def stop_ahead(self, state: State) -> float:
        kin = self.config.plant.kinematics
        return kin.angle_max_deg if state == S.S10_OPENING else kin.angle_min_deg

    def end_event(self, state: State, target: float) -> Event:
        c = self.config.controller
        if abs(target - c.open_target_deg) < 1e-9 and state == S.S10_OPENING:
            return Event.OPEN_REACHED
        if abs(target - c.close_target_deg) < 1e-9 and state == S.S9_CLOSING:
            return Event.CLOSE_REACHED
        return Event.HOLD_REACHED

    def rest_events(self, state: State, age: float, feedback: float, r: Readings
                    ) -> Sequence[Event]:
        """Events of the states that are not strokes."""
        if state != _INITIALISING and state != _PRELOADING and state != _ESD:
            return _NO_EVENTS  # (most periods: holding, or at an end)
        c = self.config.controller
        closed = feedback <= self._closed_limit
        if state == _INITIALISING:
            if age >= c.init_time and closed and self.settled():
                return [Event.INIT_OK]
            if age >= c.esd_timeout:
                return [Event.INIT_FAILED]
        elif state == _PRELOADING:
            if r.p_spring * BAR >= self.config.plant.preloaded_pressure:
                return [Event.PRELOADED]
            if age >= c.preload_timeout:
                return [Event.PRELOAD_TIMEOUT]
        elif state == _ESD and age >= c.esd_min_time and closed and self.settled():
            return [Event.CLOSED_BY_SPRING]
        return _NO_EVENTS
