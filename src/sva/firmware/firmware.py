"""The actuator controller's firmware: everything that runs inside the SVA's controller.

:meth:`Firmware.step` is the one entry point of a control period::

    drive, status = firmware.step(readings, dt)

It sees only its :class:`~sva.firmware.io.Readings` and the commands it is given, and it owns
all of its state: constructing a new :class:`Firmware` is a reset (NMT reset node), after which
:meth:`Firmware.boot` finds the valve where it is.

Order within a period ending at ``readings.t``:
  1. the twin integrates the last drive command with the drive's measured speed;
  2. detectors and the redundancy manager choose each value's source (sensor or twin);
  3. the estimators take their observations (only in their causal state, only from vouched
     samples); at rest, a vouched position sensor re-anchors the twin;
  4. the supervision raises the period's events; the controller computes the next drive.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from typing import Any, Final, NamedTuple

from sva.config.schema import BAR, DEG_TO_RAD, RAD_TO_DEG, RPM, ActuatorConfig
from sva.control.controller import PositionController
from sva.control.fsm import Event, GuardContext, StateMachine, Transition
from sva.firmware.io import DriveCommand, Readings
from sva.firmware.parts import build_channels, build_estimators, position_band
from sva.firmware.status import Status, StrokeSummary
from sva.firmware.supervision import REST_STATES, STROKE_STATES, Stall, Supervisor
from sva.firmware.trust import Trust
from sva.profile import Command, EstimatorFlags, Refusal, State
from sva.redundancy.detectors import OutOfRangeDetector, StuckAtDetector
from sva.redundancy.manager import RedundancyEvent
from sva.twin.model import DigitalTwin
from sva.twin.wear import WearMonitor

log = logging.getLogger(__name__)

S = State
# Read every period: module constants (an enum member looked up on its class costs ~75 ns;
# Final: a compiled build keeps them in C statics, not in the module's dict).
_OPENING: Final = S.S10_OPENING
_CLOSING: Final = S.S9_CLOSING
_STROKE_STATES: Final = STROKE_STATES
_REST_STATES: Final = REST_STATES
# The estimator flags as ints (an IntFlag's | is a Python method: _build_status ors ints).
_OPEN_FROZEN: Final = int(EstimatorFlags.OPEN_FROZEN)
_CLOSE_FROZEN: Final = int(EstimatorFlags.CLOSE_FROZEN)
_FRICTION_FROZEN: Final = int(EstimatorFlags.FRICTION_FROZEN)

#: ``(t, state before, transition)`` after every transition.
TransitionListener = Callable[[float, State, Transition], None]


class StrokeStart(NamedTuple):
    kind: str  # "open" or "close"
    t: float
    target: float


#: Called with a :class:`StrokeStart` when a stroke begins and a :class:`StrokeSummary` when
#: it ends (a reversal gives the end of one and the start of the next, in that order).
StrokeListener = Callable[[StrokeStart | StrokeSummary], None]


_LIVE_CONTROLLER = frozenset({"max_speed_rpm", "eos_tolerance_deg", "stroke_timeout"})
_LIVE_DETECTOR = frozenset({"stuck_window", "recovery_time", "range_debounce"})


def with_settings(config: ActuatorConfig, changes: dict[str, float], creep_design: float
                  ) -> ActuatorConfig:
    """``config`` with live settings changed (validated by the dataclasses: ValueError)."""
    unknown = set(changes) - _LIVE_CONTROLLER - _LIVE_DETECTOR
    if unknown:
        raise KeyError(f"unknown settings: {', '.join(sorted(unknown))}")
    ctl_changes: dict[str, Any] = {k: v for k, v in changes.items() if k in _LIVE_CONTROLLER}
    if "max_speed_rpm" in ctl_changes:  # the creep speed can't exceed the maximum
        ctl_changes["creep_speed_rpm"] = min(creep_design, float(ctl_changes["max_speed_rpm"]))
    det_changes: dict[str, Any] = {k: (int(v) if k == "range_debounce" else v)
                                   for k, v in changes.items() if k in _LIVE_DETECTOR}
    ctl = dataclasses.replace(config.controller, **ctl_changes)
    det = dataclasses.replace(config.detector, **det_changes)
    return dataclasses.replace(config, controller=ctl, detector=det)


class _Values:
    """The configuration's values the firmware reads every period, as plain attributes (a
    compiled build reads those directly; the configuration's dataclasses stay Python): made
    at the start and after every live settings change."""

    def __init__(self, cfg: ActuatorConfig) -> None:
        e = cfg.estimator
        self.rest_settle = cfg.detector.rest_settle_time
        self.stroke_timeout = cfg.controller.stroke_timeout
        self.observe_seats = e.observe_seats
        self.settle_time = e.settle_time
        self.min_speed = e.min_speed_rpm * RPM
        self.steady_min, self.steady_max = e.steady_min_deg, e.steady_max_deg


class Firmware:
    """The controller: redundancy channels, twin, estimators, state machine, position control."""

    def __init__(self, config: ActuatorConfig | None = None) -> None:
        cfg = config or ActuatorConfig()
        self.config = cfg
        self._values = _Values(cfg)
        self.dt = cfg.controller.period
        self.twin = DigitalTwin(cfg.plant, cfg.twin)
        self.controller = PositionController(cfg.controller)
        self.fsm = StateMachine(S.S1_OFF)
        self.channels = build_channels(cfg)
        self.est_open, self.est_close, self.est_friction = build_estimators(cfg, self.twin)
        self.wear = WearMonitor(cfg.estimator.trend_strokes)
        self.supervisor = Supervisor(cfg)
        self.drive = DriveCommand(powered=False, solenoid_energised=False)
        self.target = cfg.controller.close_target_deg
        self.last_refusal = Refusal.NONE
        self.last_command = Command.NONE
        self.booted = False
        self.readings: Readings | None = None
        # The status is built when someone reads it (a simulation reads it a few times per
        # stroke, not every period): what the last period left to publish, and its Status.
        self._publish: tuple[Readings, float, float, float] | None = None
        self._status: Status | None = None
        #: The friction estimate the last period published (Status.coulomb), kept without
        #: building the Status: a stroke's record takes it when the stroke ends.
        self.published_coulomb = 0.0
        self.transition_listeners: list[TransitionListener] = []
        self.stroke_listeners: list[StrokeListener] = []
        self._t = 0.0
        self._motion_start = 0.0
        self._n_updates = 0
        self._creep_design = cfg.controller.creep_speed_rpm
        self._stroke: StrokeStart | None = None
        self.trust = Trust(cfg, self.twin, self.channels,
                           (self.est_open, self.est_close, self.est_friction),
                           self._push_parameters)
        self.uncertainty = self.trust.uncertainty

    # ---- boot and step -------------------------------------------------------------------------
    def boot(self, readings: Readings) -> Status:
        """Power-on (or reset) with the first readings: find the valve where it is.

        The spring cylinder's pressure says whether the fail-safe spring is preloaded; a
        plausible position reading anchors the twin. Preloaded: S4 at the closed end, S5 at the
        open end, S6 (holding) in between or with no plausible position (motion is then refused
        with NO_POSITION_SOURCE until a sensor is vouched for). Not preloaded: S1 (off).
        """
        c = self.config.controller
        preloaded = self._preloaded(readings)
        lo, hi = position_band(self.config)
        plausible = lo <= readings.position <= hi
        if not preloaded:
            state = S.S1_OFF
        elif plausible and readings.position <= c.close_target_deg + c.closed_tolerance_deg:
            state = S.S4_CLOSED
        elif plausible and readings.position >= c.open_target_deg - c.closed_tolerance_deg:
            state = S.S5_OPEN
            self.target = c.open_target_deg
        else:
            state = S.S6_HOLDING
            if plausible:
                self.target = readings.position
        self.twin.set_spring(preloaded)
        self.fsm.reset(state, readings.t)
        self.booted = True
        self._process(readings, self.dt, anchor=plausible)
        status = self.status
        assert status is not None  # just published
        self.drive = self.controller.update(state, self.target, status.position).drive
        log.info("t=%.2f firmware booted in %s at %.2f deg%s", readings.t, state.name,
                 readings.position, "" if plausible else " (position implausible)")
        return status

    def step(self, readings: Readings, dt: float) -> tuple[DriveCommand, Status]:
        """One control period that ended with ``readings``: the next drive and the status."""
        drive = self.advance(readings, dt)
        status = self.status
        assert status is not None  # just published
        return drive, status

    def advance(self, readings: Readings, dt: float) -> DriveCommand:
        """:meth:`step` without building the period's :class:`Status` (read :attr:`status`
        when it is needed: it is the same record, built from the same values)."""
        if not self.booted:
            self.boot(readings)
            return self.drive
        self.twin.step(self.drive, readings.motor_speed, dt)
        self._process(readings, dt, control=True)
        return self.drive

    @property
    def status(self) -> Status | None:
        """What the last period published (None before the boot)."""
        if self._status is None and self._publish is not None:
            self._status = _build_status(self, *self._publish)
        return self._status

    @property
    def published_twin_torque(self) -> float:
        """The twin's torque the last period published (Status.torque_twin)."""
        return self._publish[3] if self._publish is not None else 0.0

    def _freeze_status(self) -> None:
        """Build the last period's status now: something is about to change what it shows
        (a command, a setting), and it must show the period as it ended."""
        self.status  # noqa: B018 -- the property builds and keeps it

    # ---- commands ----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self._t

    @property
    def state(self) -> State:
        return self.fsm.state

    @property
    def open_loop_strokes(self) -> int:
        """Strokes since the twin was last anchored to a vouched sensor."""
        return self.trust.open_loop_strokes

    def feedback(self) -> float:
        """The controller's position feedback (deg)."""
        return self.channels["position"].value

    def check_command(self, cmd: Command | int, target: float | None = None) -> Refusal:
        """Would ``cmd`` be accepted now? No side effects."""
        try:
            cmd = Command(cmd)
        except ValueError:
            return Refusal.UNKNOWN_COMMAND
        if cmd == Command.NONE:
            return Refusal.NONE
        probe = StateMachine(self.fsm.state)
        ref, _ = probe.command(cmd, self._guard_context(self._target_for(cmd, target)), self.t)
        return ref

    def command(self, cmd: Command | int, target: float | None = None) -> Refusal:
        """Apply a command; returns Refusal.NONE if accepted (the reason otherwise)."""
        try:
            cmd = Command(cmd)
        except ValueError:
            self._freeze_status()
            self.last_refusal = Refusal.UNKNOWN_COMMAND
            return self.last_refusal
        if cmd == Command.NONE:
            return Refusal.NONE
        self._freeze_status()
        tgt = self._target_for(cmd, target)
        before = self.fsm.state
        ref, tr = self.fsm.command(cmd, self._guard_context(tgt), self.t)
        self.last_refusal = ref
        if ref == Refusal.NONE:
            self.last_command = cmd
            if cmd in (Command.OPEN, Command.CLOSE, Command.GOTO):
                self.target = tgt
            if tr is not None:
                self._on_transition(before, tr)
            log.info("t=%.2f command %s accepted (%s)", self.t, cmd.name,
                     tr.name if tr else "no transition")
        else:
            log.info("t=%.2f command %s refused in %s: %s", self.t, cmd.name,
                     self.fsm.state.name, ref.name)
        return ref

    def set_target(self, deg: float) -> None:
        self._freeze_status()
        self.target = float(deg)

    def update_settings(self, **changes: float) -> None:
        """Change controller/detector settings live (from the bus).

        Keys: max_speed_rpm, eos_tolerance_deg, stroke_timeout (controller); stuck_window,
        recovery_time, range_debounce (detector). Values are validated by the dataclasses.
        """
        config = with_settings(self.config, changes, self._creep_design)
        self._freeze_status()
        self.config = config
        self._values = _Values(config)
        ctl, det = self.config.controller, self.config.detector
        self.supervisor.config = self.config
        self.controller.params = ctl
        self.controller.set_max_speed(ctl.max_speed_rpm)
        for ch in self.channels.values():
            ch.recovery_time = det.recovery_time
            for _, _, d in ch.detectors:
                if isinstance(d, StuckAtDetector):
                    d.window = det.stuck_window
                elif isinstance(d, OutOfRangeDetector):
                    d.debounce = det.range_debounce

    def redundancy_events(self) -> list[RedundancyEvent]:
        return sorted(self.channels["position"].events + self.channels["torque"].events,
                      key=lambda e: e.t)

    # ---- one period ------------------------------------------------------------------------
    def _process(self, r: Readings, dt: float, *, anchor: bool = False,
                 control: bool = False) -> None:
        t = r.t
        self.published_coulomb = self.est_friction.coulomb  # as the last period ended
        self._t = t
        self.readings = r
        twin = self.twin
        twin_out = twin.outputs()
        if anchor:
            twin.anchor(r.position)
            self.uncertainty.anchor(self.trust.sigma_position)
        twin_deg = twin_out.angle * RAD_TO_DEG
        self.trust.track()
        state = self.fsm.state
        at_rest = state in _REST_STATES and t - self.fsm.since >= self._values.rest_settle
        feedback, torque = self.trust.update(r, dt, twin_deg, twin_out.torque, at_rest)
        self._estimate(state, r, twin_deg)
        self.trust.anchor_at_rest(r, at_rest)
        if control:
            ctl = self.controller.update(state, self.target, feedback)
            self._events(r, feedback, ctl.reached)
            if self.fsm.state != state:  # the new state's outputs take effect at once
                ctl = self.controller.update(self.fsm.state, self.target, feedback)
            self.drive = ctl.drive
            # An event may have moved the feedback (a stall on the stop ahead anchors the twin
            # there): publish what the controller now believes, with the state it led to.
            feedback = self.channels["position"].value
            self.supervisor.record(feedback)
        self._publish = (r, feedback, torque, twin_out.torque)
        self._status = None

    def _estimate(self, state: State, r: Readings, twin_deg: float) -> None:
        """Estimation, only in the causal states, only from samples every detector vouches for:
        a fault still being debounced (UNKNOWN) must not reach a Kalman filter."""
        t, dt = r.t, self.dt
        pos_ok = self.trust.position_usable()
        tq_ok = self.channels["torque"].sample_ok
        twin = self.twin
        if state == _OPENING:
            self.est_open.sample(t, self._piston(r.position), r.motor_speed, dt, pos_ok,
                                 twin.absorbed, twin.leak_time)
        elif state == _CLOSING:
            self.est_close.sample(t, self._piston(r.position), r.motor_speed, dt, pos_ok,
                                  twin.absorbed, twin.leak_time)
        # Frozen = estimation suspended because its sensor is not healthy (0x2200 sub 9).
        # (at rest: frozen while a detector objects, not while the rest reference is built)
        stroking = state in _STROKE_STATES
        pos_usable = pos_ok if stroking else self.channels["position"].ok_now
        self.est_open.filter.frozen = self.est_close.filter.frozen = not pos_usable
        if stroking:
            # The twin models the seats: their zones are observed too (the seat friction), with
            # the seat term at the vouched sensor's angle (an untrained twin lags by degrees).
            v = self._values
            seat = 0.0
            if v.observe_seats:
                seat = twin.seat_proximity(r.position * DEG_TO_RAD if pos_ok else None)
            # Steady motion (the load's torque is what the load module describes), away from
            # the seats or in a seat zone the twin models.
            steady = (t - self._motion_start >= v.settle_time
                      and abs(r.motor_speed) >= v.min_speed
                      and (v.steady_min <= twin_deg <= v.steady_max or seat > 0.0))
            direction = 1.0 if twin.speed > 0.0 else -1.0 if twin.speed < 0.0 else 0.0
            self.est_friction.sample(t, r.torque, direction, twin.viscous * twin.speed, tq_ok,
                                     steady, proximity=seat)
        else:
            self.est_friction.filter.frozen = not self.channels["torque"].ok_now
        n_updates = (len(self.est_open.filter.history) + len(self.est_close.filter.history)
                     + len(self.est_friction.filter.history))
        if n_updates != self._n_updates:
            self._n_updates = n_updates
            self._push_parameters()

    # ---- supervision -----------------------------------------------------------------------
    def _preloaded(self, r: Readings) -> bool:
        c, p = self.config.controller, self.config.plant
        return r.p_spring * BAR >= p.spring_full_pressure - c.preloaded_margin_bar * BAR

    def _guard_context(self, target: float) -> GuardContext:
        c = self.config.controller
        r = self.readings
        return GuardContext(
            position=self.feedback(), target=target, open_target=c.open_target_deg,
            close_target=c.close_target_deg,
            position_source_ok=not self.channels["position"].faulty or (
                self.twin.anchored
                and self.trust.open_loop_strokes < self.config.twin.max_open_loop_strokes),
            preloaded=r is not None and self._preloaded(r),
            eos_tolerance=c.eos_tolerance_deg)

    def _target_for(self, cmd: Command, target: float | None) -> float:
        c = self.config.controller
        if cmd == Command.OPEN:
            return c.open_target_deg
        if cmd == Command.CLOSE:
            return c.close_target_deg
        if cmd == Command.GOTO:
            return self.target if target is None else target
        return self.target

    def _events(self, r: Readings, feedback: float, reached: bool) -> None:
        sup = self.supervisor
        state = self.fsm.state
        t = r.t
        events: Sequence[Event] = ()
        if state in _STROKE_STATES:
            stalled = sup.stalled(t, r)  # every period: it times the stall
            if reached:
                events = (sup.end_event(state, self.target),)
            elif stalled:
                events = (self._on_stall(state, t, feedback),)
            elif t - self.fsm.since >= self._values.stroke_timeout:
                events = (Event.STROKE_FAULT,)
        else:
            events = sup.rest_events(state, t - self.fsm.since, feedback, r)
        if not events:
            return
        ctx = self._guard_context(self.target)
        for event in events:
            before = self.fsm.state
            tr = self.fsm.event(event, ctx, t)
            if tr is not None:
                self._on_transition(before, tr)

    def _on_stall(self, state: State, t: float, feedback: float) -> Event:
        # Stalled: on the stop ahead this is the end of the stroke (the valve is on a
        # mechanical stop, a fact the twin is re-anchored to); elsewhere it is jammed.
        pos_ch = self.channels["position"]
        kind = self.supervisor.stall_kind(state, feedback, pos_ch.faulty)
        if kind == Stall.JAMMED:
            log.warning("t=%.2f valve stalled at %.2f deg: jammed", t, feedback)
            return Event.STROKE_FAULT
        stop = self.supervisor.stop_ahead(state)
        log.warning("t=%.2f stall on the %s stop at feedback %.2f deg", t,
                    "open" if state == S.S10_OPENING else "closed", feedback)
        self.twin.anchor(stop)
        self.uncertainty.anchor(self.config.sensors.position.quantum)  # the stop is known
        pos_ch.value = stop if pos_ch.faulty else feedback
        return self.supervisor.end_event(state, self.target)

    # ---- transitions and strokes -----------------------------------------------------------
    def _piston(self, deg: float) -> float:
        return self.twin.kin.position(deg * DEG_TO_RAD)

    def _push_parameters(self) -> None:
        tw = self.twin
        tw.eta_open = self.est_open.eta
        tw.eta_close = self.est_close.eta
        tw.coulomb = self.est_friction.coulomb
        tw.process_torque = self.est_friction.process_torque
        tw.seat_torque = max(self.est_friction.seat_torque, 0.0)  # friction can't push

    def _on_transition(self, before: State, tr: Transition) -> None:
        t = self.t
        log.debug("t=%.2f %s: %s -> %s", t, tr.name, before.name, tr.target.name)
        for listener in list(self.transition_listeners):
            listener(t, before, tr)
        if tr.target in (S.S2_INITIALISING, S.S7_ESD):
            self.uncertainty.lose()  # the spring closes the valve: no flow model to trust
        if before in STROKE_STATES:
            self._end_stroke(before, tr.target)
        if tr.target in STROKE_STATES:
            self._begin_stroke(tr.target)

    def _begin_stroke(self, state: State) -> None:
        self.controller.start_stroke(self.target, self.feedback())
        self._motion_start = self.trust.last_stroke_start = self.t
        self.supervisor.start_stroke()
        self.uncertainty.start_motion(self.config.detector.twin_start_error_deg)
        if self.channels["position"].faulty:
            self.trust.open_loop_strokes += 1
        est = self.est_open if state == S.S10_OPENING else self.est_close
        est.abort()
        self._stroke = StrokeStart("open" if state == S.S10_OPENING else "close", self.t,
                                   self.target)
        for listener in list(self.stroke_listeners):
            listener(self._stroke)

    def _end_stroke(self, state: State, new: State) -> None:
        est = self.est_open if state == S.S10_OPENING else self.est_close
        r = self.readings
        reading = r.position if r is not None else self.feedback()
        pos_ch = self.channels["position"]
        est.finish(self.t, self._piston(reading), self.trust.position_usable(),
                   self.twin.absorbed, self.twin.leak_time)
        self._push_parameters()
        self.wear.end_stroke("open" if state == S.S10_OPENING else "close", est.eta, est.steps,
                             self.est_friction.coulomb)
        start, self._stroke = self._stroke, None
        if start is None:
            return
        summary = StrokeSummary(
            kind=start.kind, t_start=start.t, t_end=self.t, target=start.target, end_state=new,
            twin_end=self.twin.angle_deg, sensor_end=reading, feedback_end=self.feedback(),
            feedback_source=pos_ch.source, eta_estimate=est.eta, eta_variance=est.variance)
        for listener in list(self.stroke_listeners):
            listener(summary)


def _build_status(fw: Firmware, r: Readings, feedback: float, torque: float,
                  twin_torque: float) -> Status:
    """The Status a period ended with: ``fw`` as the period left it, and what the period
    computed (built when read: see :attr:`Firmware.status`).

    Built positionally, in Status's field order, with the tuple's own constructor: a
    simulation with a faulty sensor reads it every period, and the NamedTuple's keyword
    constructor (a Python function of 42 arguments) costs several times more
    (tests/firmware/test_status_fields.py checks every field against its source)."""
    pos_ch, tq_ch = fw.channels["position"], fw.channels["torque"]
    eo, ec, ef = fw.est_open, fw.est_close, fw.est_friction
    fvar = ef.filter.variance
    flags = (_OPEN_FROZEN if eo.filter.frozen else 0) \
        | (_CLOSE_FROZEN if ec.filter.frozen else 0) \
        | (_FRICTION_FROZEN if ef.filter.frozen else 0)
    w = fw.wear.status_fields(eo, ec, ef)
    return tuple.__new__(Status, (
        r.t, fw.fsm.state, fw.last_refusal, fw.last_command, fw.target,
        feedback, pos_ch.source, r.position, fw.twin.angle_deg,
        torque, tq_ch.source, r.torque, twin_torque,
        r.p_a, r.p_b, r.p_spring, r.p_comp, r.oil_temperature, r.motor_speed / RPM,
        r.motor_current,
        eo.eta, eo.variance, ec.eta, ec.variance, ef.coulomb, float(fvar[0]),
        ef.process_torque, float(fvar[1]),
        flags, pos_ch.flags(), tq_ch.flags(),
        w["seat_torque"], w["seat_torque_var"], w["eta_open_trend"], w["eta_close_trend"],
        w["coulomb_trend"], w["strokes"], w["wear_flags"], w["open_steps"], w["close_steps"],
        w["last_open_step"], w["last_close_step"]))
