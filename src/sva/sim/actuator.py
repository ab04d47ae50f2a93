"""One actuator loop: plant, sensors, twin, estimators, detectors, redundancy, FSM, controller.

:meth:`Actuator.step` advances one control period.  ``svasim`` calls it as fast as it can;
``svanode`` calls it from a real-time loop.  There is no other implementation of the physics.

Order within a period [t_k, t_k+1]:
  1. the plant integrates the controller's output u_k (``plant_substeps`` implicit steps);
  2. the twin integrates u_k with the drive's measured speed (mean over the period, what an
     encoder count gives);
  3. sensors are sampled at t_k+1; detectors and the redundancy manager choose each value's
     source (sensor or twin);
  4. the estimators take their observations (only in their causal state, only from healthy
     sensors); at rest, a healthy position sensor re-anchors the twin;
  5. the state machine takes the loop's events; the controller computes u_k+1.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from sva.config.schema import BAR, RPM, ActuatorConfig
from sva.control.controller import PositionController
from sva.control.fsm import GuardContext, StateMachine, Transition
from sva.plant.model import PlantModel, PlantState, step
from sva.plant.sensors import AnalogueSensor, Fault, NoiseSource
from sva.profile import Command, FaultKind, Refusal, Source, State
from sva.redundancy.detectors import OutOfRangeDetector, StuckAtDetector
from sva.redundancy.manager import FLAG_RANGE, FLAG_STUCK, RedundancyEvent, SensorChannel
from sva.twin.estimators import EfficiencyEstimator, FrictionEstimator, displacement_sigma
from sva.twin.model import DigitalTwin

log = logging.getLogger(__name__)

S = State
SENSORS = ("position", "torque")
_STROKE_STATES = (S.S9_CLOSING, S.S10_OPENING)
_REST_STATES = (S.S4_CLOSED, S.S5_OPEN, S.S6_HOLDING, S.S8_SAFE, S.S11_FAULT)


class Snapshot(NamedTuple):
    """Everything the loop publishes after a period (the node maps it onto the OD)."""

    t: float
    state: State
    last_refusal: Refusal
    last_command: Command
    target: float  # deg
    # position (deg)
    position: float  # reported: sensor, or twin when substituted
    position_source: Source
    position_sensor: float
    position_twin: float
    position_true: float
    # torque (Nm)
    torque: float
    torque_source: Source
    torque_sensor: float
    torque_twin: float
    torque_true: float
    # pressures (bar abs) and drive signals
    p_a: float
    p_b: float
    p_spring: float
    p_comp: float
    oil_temperature: float
    motor_speed_rpm: float
    motor_current: float
    # twin parameters
    eta_open: float
    eta_open_var: float
    eta_close: float
    eta_close_var: float
    coulomb: float
    coulomb_var: float
    process_torque: float
    process_torque_var: float
    estimator_flags: int  # bit0 open frozen, bit1 close frozen, bit2 friction frozen
    position_flags: int
    torque_flags: int


@dataclass(slots=True)
class StrokeRecord:
    """A completed S9/S10 episode with the plant's truth over the same interval."""

    kind: str  # "open" or "close"
    t_start: float
    t_end: float = 0.0
    target: float = 0.0
    end_state: str = ""
    plant_end: float = 0.0  # deg
    twin_end: float = 0.0
    sensor_end: float = 0.0
    feedback_end: float = 0.0
    feedback_source: str = "sensor"
    eta_true_rated: float = 0.0  # 1 - true leaked volume / (D * omega_ref * T): the parameter
    eta_true_stroke: float = 0.0  # A*|dx| / (D*|integral omega|)
    eta_estimate: float = 0.0
    eta_variance: float = 0.0
    x0: float = 0.0
    disp0: float = 0.0
    leak0: float = 0.0


class Actuator:
    """The whole simulated actuator with a single step API."""

    def __init__(self, config: ActuatorConfig | None = None) -> None:
        cfg = config or ActuatorConfig()
        self.config = cfg
        self.model = PlantModel(cfg.plant)
        self.dt = cfg.controller.period
        self.n_sub = cfg.controller.plant_substeps
        self.dt_sub = self.dt / self.n_sub
        self.rng = np.random.default_rng(cfg.seed)
        noise = NoiseSource(self.rng)
        self._noise = noise
        sc = cfg.sensors
        self.sensors = {
            "position": AnalogueSensor(sc.position, noise),
            "torque": AnalogueSensor(sc.torque, noise),
        }
        self.pressure_sensors = [AnalogueSensor(sc.pressure, noise) for _ in range(4)]
        self.twin = DigitalTwin(cfg.plant, cfg.twin)
        self.controller = PositionController(cfg.controller)
        self.fsm = StateMachine(S.S4_CLOSED if cfg.start_preloaded else S.S1_OFF)
        self._build_detectors()
        self._build_estimators()
        self.plant: PlantState = self.model.initial_state(0.0, preloaded=cfg.start_preloaded)
        self.twin.set_spring(cfg.start_preloaded)
        self.u = self.controller.update(self.fsm.state, 0.0, 0.0).plant
        self.target = cfg.controller.close_target_deg
        self.last_refusal = Refusal.NONE
        self.last_command = Command.NONE
        self.transitions: list[tuple[float, Transition]] = []
        self.strokes: list[StrokeRecord] = []
        self._stroke: StrokeRecord | None = None
        self._anchor_avg: float | None = None
        self._omega_meas = 0.0
        self._pos_reading = 0.0  # the latest position-sensor reading (ends a stroke's window)
        self._p_meas = [0.0, 0.0, 0.0, 0.0]
        self._motion_start = 0.0
        self._n_updates = 0
        self._open_loop_strokes = 0  # strokes since the twin was last anchored to the sensor
        self._creep_design = cfg.controller.creep_speed_rpm
        self._stall_since: float | None = None
        self._stuck_ref = 0.0
        self._last_path = 0.0
        self._recent: deque[float] = deque(maxlen=20)  # feedback over the last 0.2 s
        pos = cfg.sensors.position
        self._anchor_gate = 0.5 + 6.0 * pos.noise_std + 2.0 * pos.quantum  # deg
        # Anchor only once the detectors' windows no longer hold samples from the stroke.
        self._anchor_delay = max(cfg.detector.stuck_window,
                                 cfg.detector.range_debounce * cfg.controller.period)
        self.snapshot = self._sample_and_publish(first=True)

    # ---- construction helpers -----------------------------------------------------------------
    def _build_detectors(self) -> None:
        d = self.config.detector
        kin = self.config.plant.kinematics
        pos_q = self.config.sensors.position.quantum
        tq_q = self.config.sensors.torque.quantum
        self.channels = {
            "position": SensorChannel("position", [
                ("stuck", FLAG_STUCK, StuckAtDetector(d.stuck_window, max(
                    d.stuck_threshold_deg, 2.0 * pos_q), min_motion=d.stuck_min_motion_deg)),
                ("range", FLAG_RANGE, OutOfRangeDetector(kin.angle_min_deg - d.range_margin_deg,
                                                         kin.angle_max_deg + d.range_margin_deg,
                                                         d.range_debounce)),
            ], d.recovery_time),
            "torque": SensorChannel("torque", [
                ("stuck", FLAG_STUCK, StuckAtDetector(d.stuck_window, max(
                    d.stuck_torque_threshold, 2.0 * tq_q))),
                ("range", FLAG_RANGE, OutOfRangeDetector(-d.torque_valid_abs, d.torque_valid_abs,
                                                         d.range_debounce)),
            ], d.recovery_time),
        }

    def _build_estimators(self) -> None:
        cfg = self.config
        e = cfg.estimator
        pos = cfg.sensors.position
        sigma_dx = displacement_sigma(pos.noise_std, pos.quantum, self.twin.kin.arm(0.05))
        common = dict(window=e.window, min_window=e.min_window, disp=self.twin.disp,
                      area=self.twin.area, omega_ref=self.twin.omega_ref, sigma_dx=sigma_dx)
        self.est_open = EfficiencyEstimator(cfg.twin.eta_open_init, e.eta_var_init, e.eta_q,
                                            e.eta_r_floor, **common)
        self.est_close = EfficiencyEstimator(cfg.twin.eta_close_init, e.eta_var_init, e.eta_q,
                                             e.eta_r_floor, **common)
        self.est_friction = FrictionEstimator(
            cfg.twin.coulomb_init, cfg.twin.process_torque_init, e.friction_var_init,
            e.friction_q, e.friction_r_floor, window=e.window,
            sigma_torque=cfg.sensors.torque.noise_std)

    # ---- public API -----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def state(self) -> State:
        return self.fsm.state

    def feedback(self) -> float:
        """The controller's position feedback (deg)."""
        return self.channels["position"].value

    def _guard_context(self, target: float) -> GuardContext:
        c = self.config.controller
        return GuardContext(
            position=self.feedback(), target=target, open_target=c.open_target_deg,
            close_target=c.close_target_deg,
            position_source_ok=not self.channels["position"].faulty or (
                self.twin.anchored
                and self._open_loop_strokes < self.config.twin.max_open_loop_strokes),
            preloaded=self._p_meas[2] * BAR >= self.model.p_s_hi - 2.0 * BAR,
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
            self.last_refusal = Refusal.UNKNOWN_COMMAND
            return self.last_refusal
        if cmd == Command.NONE:
            return Refusal.NONE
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
            log.info("t=%.2f command %s refused: %s", self.t, cmd.name, ref.name)
        return ref

    def set_target(self, deg: float) -> None:
        self.target = float(deg)

    def update_settings(self, **changes: float) -> None:
        """Change controller/detector settings live (from the bus).

        Keys: max_speed_rpm, eos_tolerance_deg, stroke_timeout (controller); stuck_window,
        recovery_time, range_debounce (detector).  Values are validated by the dataclasses.
        """
        ctl_keys = {"max_speed_rpm", "eos_tolerance_deg", "stroke_timeout"}
        det_keys = {"stuck_window", "recovery_time", "range_debounce"}
        unknown = set(changes) - ctl_keys - det_keys
        if unknown:
            raise KeyError(f"unknown settings: {', '.join(sorted(unknown))}")
        ctl_changes: dict[str, Any] = {k: v for k, v in changes.items() if k in ctl_keys}
        if "max_speed_rpm" in ctl_changes:  # the creep speed can't exceed the maximum
            ctl_changes["creep_speed_rpm"] = min(self._creep_design,
                                                 float(ctl_changes["max_speed_rpm"]))
        det_changes: dict[str, Any] = {k: (int(v) if k == "range_debounce" else v)
                                       for k, v in changes.items() if k in det_keys}
        ctl = dataclasses.replace(self.config.controller, **ctl_changes)
        det = dataclasses.replace(self.config.detector, **det_changes)
        self.config = dataclasses.replace(self.config, controller=ctl, detector=det)
        self.controller.params = ctl
        self.controller.set_max_speed(ctl.max_speed_rpm)
        self._anchor_delay = max(det.stuck_window, det.range_debounce * ctl.period)
        for ch in self.channels.values():
            ch.recovery_time = det.recovery_time
            for _, _, d in ch.detectors:
                if isinstance(d, StuckAtDetector):
                    d.window = det.stuck_window
                elif isinstance(d, OutOfRangeDetector):
                    d.debounce = det.range_debounce

    def inject_fault(self, sensor: str, kind: FaultKind | int, value: float = 0.0) -> None:
        if sensor not in self.sensors:
            raise KeyError(f"unknown sensor {sensor!r} (expected one of {', '.join(SENSORS)})")
        self.sensors[sensor].inject(Fault(FaultKind(kind), value, self.t))
        log.info("t=%.2f fault injected on %s: %s %.3g", self.t, sensor,
                    FaultKind(kind).name, value)

    def clear_fault(self, sensor: str) -> None:
        if sensor not in self.sensors:
            raise KeyError(f"unknown sensor {sensor!r}")
        self.sensors[sensor].clear()
        log.info("t=%.2f fault cleared on %s", self.t, sensor)

    def redundancy_events(self) -> list[RedundancyEvent]:
        return sorted(self.channels["position"].events + self.channels["torque"].events,
                      key=lambda e: e.t)

    # ---- the loop ------------------------------------------------------------------------
    def step(self) -> Snapshot:
        """Advance one control period and return the published snapshot."""
        u = self.u
        m = self.model
        s = self.plant
        dt_sub = self.dt_sub
        omega_sum = 0.0
        for _ in range(self.n_sub):
            s = step(s, u, m, dt_sub)
            omega_sum += s.omega
        self.plant = s
        noise_rpm = self.config.sensors.motor_speed_noise_rpm
        self._omega_meas = omega_sum / self.n_sub + noise_rpm * RPM * self._noise.normal()
        self.twin.step(u, self._omega_meas, self.dt)
        self.snapshot = self._sample_and_publish()
        return self.snapshot

    def _sample_and_publish(self, first: bool = False) -> Snapshot:
        t = self.plant.t
        dt = self.dt
        twin = self.twin
        out = self.model.outputs(self.plant)
        twin_out = twin.outputs()
        true_deg = math.degrees(out.angle)
        pos_sensor, tq_sensor = self.sensors["position"], self.sensors["torque"]
        pos_reading = pos_sensor.read(true_deg, t)
        tq_reading = tq_sensor.read(out.stem_torque, t)
        self._pos_reading = pos_reading
        ps = self.pressure_sensors
        p_meas = [ps[0].read(out.p_a / BAR, t), ps[1].read(out.p_b / BAR, t),
                  ps[2].read(out.p_s / BAR, t), ps[3].read(out.p_comp / BAR, t)]
        self._p_meas = p_meas
        if first:
            twin.anchor(pos_reading)
            self._anchor_avg = pos_reading
        twin_deg = math.degrees(twin_out.angle)
        pos_ch = self.channels["position"]
        tq_ch = self.channels["torque"]
        # The stuck detector compares the sensor's motion with the twin's modelled motion, but
        # not while the pressures say the valve is stalled: a jammed valve is not a sensor fault.
        path = twin.path_deg
        if abs(p_meas[0] - p_meas[1]) < self.config.controller.stall_dp_bar:
            self._stuck_ref += path - self._last_path
        self._last_path = path
        feedback = pos_ch.update(t, dt, pos_reading, twin_deg, self._stuck_ref)
        torque = tq_ch.update(t, dt, tq_reading, twin_out.torque)
        # Estimation takes only samples every detector vouches for: a fault still being
        # debounced (UNKNOWN) must not reach a Kalman filter.
        pos_ok = pos_ch.sample_ok
        tq_ok = tq_ch.sample_ok
        state = self.fsm.state

        # Estimation, only in the causal states, only from healthy sensors.
        if state == S.S10_OPENING:
            self.est_open.sample(t, self._piston(pos_reading), self._omega_meas, dt, pos_ok,
                                 self.twin.absorbed)
        elif state == S.S9_CLOSING:
            self.est_close.sample(t, self._piston(pos_reading), self._omega_meas, dt, pos_ok,
                                  self.twin.absorbed)
        # Frozen = estimation suspended because its sensor is not healthy (0x2200 sub 9).
        self.est_open.filter.frozen = self.est_close.filter.frozen = not pos_ok
        if state in _STROKE_STATES:
            e = self.config.estimator
            steady = (t - self._motion_start >= e.settle_time
                      and abs(self._omega_meas) >= e.min_speed_rpm * RPM
                      and 6.0 <= twin_deg <= 84.0)
            direction = 1.0 if self.twin.speed > 0.0 else -1.0 if self.twin.speed < 0.0 else 0.0
            self.est_friction.sample(t, tq_reading, direction,
                                     self.twin.viscous * self.twin.speed, tq_ok, steady)
        else:
            self.est_friction.filter.frozen = not tq_ok
        n_updates = (len(self.est_open.filter.history) + len(self.est_close.filter.history)
                     + len(self.est_friction.filter.history))
        if n_updates != self._n_updates:
            self._n_updates = n_updates
            self._push_parameters()

        # Digital shadow: a healthy sensor re-anchors the twin while the valve is at rest.
        # Only samples every detector vouches for, and plausible for a valve at rest (a jump is
        # a fault still being debounced, not motion).
        if state in _REST_STATES and pos_ch.sample_ok:
            avg = self._anchor_avg
            if avg is None:
                self._anchor_avg = pos_reading
            elif abs(pos_reading - avg) <= self._anchor_gate:
                self._anchor_avg = avg + dt / self.config.twin.anchor_time_constant * (
                    pos_reading - avg)
            if self._anchor_avg is not None and t - self.fsm.since >= self._anchor_delay:
                self.twin.anchor(self._anchor_avg)
                self._open_loop_strokes = 0
        elif state not in _REST_STATES:
            self._anchor_avg = None

        if not first:
            ctl = self.controller.update(state, self.target, feedback)
            self._events(t, feedback, ctl.reached)
            if self.fsm.state != state:  # the new state's outputs take effect at once
                ctl = self.controller.update(self.fsm.state, self.target, feedback)
            self.u = ctl.plant
            self._recent.append(feedback)

        fo, fc, ff = (self.est_open.filter.frozen, self.est_close.filter.frozen,
                      self.est_friction.filter.frozen)
        fvar = self.est_friction.filter.variance
        return Snapshot(
            t=t, state=self.fsm.state, last_refusal=self.last_refusal,
            last_command=self.last_command, target=self.target,
            position=feedback, position_source=pos_ch.source, position_sensor=pos_reading,
            position_twin=twin.angle_deg, position_true=true_deg,
            torque=torque, torque_source=tq_ch.source, torque_sensor=tq_reading,
            torque_twin=twin_out.torque, torque_true=out.stem_torque,
            p_a=p_meas[0], p_b=p_meas[1], p_spring=p_meas[2], p_comp=p_meas[3],
            oil_temperature=self.config.plant.environment.oil_temperature,
            motor_speed_rpm=self._omega_meas / RPM,
            motor_current=self.plant.current + self.config.sensors.motor_current_noise
            * self._noise.normal(),
            eta_open=self.est_open.eta, eta_open_var=self.est_open.variance,
            eta_close=self.est_close.eta, eta_close_var=self.est_close.variance,
            coulomb=self.est_friction.coulomb, coulomb_var=float(fvar[0]),
            process_torque=self.est_friction.process_torque,
            process_torque_var=float(fvar[1]),
            estimator_flags=int(fo) | int(fc) << 1 | int(ff) << 2,
            position_flags=pos_ch.flags(pos_sensor.fault is not None),
            torque_flags=tq_ch.flags(tq_sensor.fault is not None))

    def _piston(self, deg: float) -> float:
        return self.twin.kin.position(math.radians(deg))

    def _push_parameters(self) -> None:
        tw = self.twin
        tw.eta_open = self.est_open.eta
        tw.eta_close = self.est_close.eta
        tw.coulomb = self.est_friction.coulomb
        tw.process_torque = self.est_friction.process_torque

    def _events(self, t: float, feedback: float, reached: bool) -> None:
        c = self.config.controller
        fsm = self.fsm
        state = fsm.state
        age = t - fsm.since
        events: list[str] = []
        if state == S.S2_INITIALISING:
            if age >= c.init_time and feedback <= c.close_target_deg + c.closed_tolerance_deg \
                    and self._settled():
                events.append("init_ok")
            elif age >= c.esd_timeout:
                events.append("init_failed")
        elif state == S.S3_PRELOADING:
            if self._p_meas[2] * BAR >= self.model.preloaded_pressure:
                events.append("preloaded")
            elif age >= c.preload_timeout:
                events.append("preload_timeout")
        elif state in _STROKE_STATES:
            stalled = self._stalled(t)
            if reached:
                events.append(self._end_event(state))
            elif stalled:
                # Stalled: on the stop ahead this is the end of the stroke (the valve is on a
                # mechanical stop, a fact the twin is re-anchored to); elsewhere it is jammed.
                kin = self.config.plant.kinematics
                stop = kin.angle_max_deg if state == S.S10_OPENING else kin.angle_min_deg
                # A healthy sensor knows where the valve is; the twin only roughly.
                zone = c.stall_zone_deg if self.channels["position"].faulty else 2.0
                if abs(stop - feedback) <= zone:
                    log.warning("t=%.2f stall on the %s stop at feedback %.2f deg", t,
                                "open" if state == S.S10_OPENING else "closed", feedback)
                    self.twin.anchor(stop)
                    self.channels["position"].value = stop if \
                        self.channels["position"].faulty else feedback
                    events.append(self._end_event(state))
                else:
                    log.warning("t=%.2f valve stalled at %.2f deg: jammed", t, feedback)
                    events.append("stroke_fault")
            elif age >= c.stroke_timeout:
                events.append("stroke_fault")
        elif state == S.S7_ESD and age >= 0.5 and \
                feedback <= c.close_target_deg + c.closed_tolerance_deg and self._settled():
            events.append("closed_by_spring")
        if not events:
            return
        ctx = self._guard_context(self.target)
        for name in events:
            before = fsm.state
            tr = fsm.event(name, ctx, t)
            if tr is not None:
                self._on_transition(before, tr)

    def _settled(self) -> bool:
        """The feedback has stayed within 0.25 deg for 0.2 s (noise-proof "at rest")."""
        r = self._recent
        return len(r) == r.maxlen and max(r) - min(r) <= 0.25

    def _end_event(self, state: State) -> str:
        c = self.config.controller
        if abs(self.target - c.open_target_deg) < 1e-9 and state == S.S10_OPENING:
            return "open_reached"
        if abs(self.target - c.close_target_deg) < 1e-9 and state == S.S9_CLOSING:
            return "close_reached"
        return "hold_reached"

    def _stalled(self, t: float) -> bool:
        """|p_A - p_B| (measured) above the stall limit for ``stall_time``."""
        c = self.config.controller
        if abs(self._p_meas[0] - self._p_meas[1]) < c.stall_dp_bar:
            self._stall_since = None
            return False
        if self._stall_since is None:
            self._stall_since = t
        return t - self._stall_since >= c.stall_time

    def _on_transition(self, before: State, tr: Transition) -> None:
        t = self.t
        self.transitions.append((t, tr))
        log.debug("t=%.2f %s: %s -> %s", t, tr.name, before.name, tr.target.name)
        if before in _STROKE_STATES:
            self._end_stroke(before, tr.target)
        if tr.target in _STROKE_STATES:
            self._begin_stroke(tr.target)

    def _begin_stroke(self, state: State) -> None:
        feedback = self.feedback()
        self.controller.start_stroke(self.target, feedback)
        self._motion_start = self.t
        self._stall_since = None
        if self.channels["position"].faulty:
            self._open_loop_strokes += 1
        est = self.est_open if state == S.S10_OPENING else self.est_close
        est.abort()
        self._stroke = StrokeRecord(
            kind="open" if state == S.S10_OPENING else "close", t_start=self.t,
            target=self.target, x0=self.plant.x, disp0=self.plant.displaced,
            leak0=self.plant.leaked)

    def _end_stroke(self, state: State, new: State) -> None:
        est = self.est_open if state == S.S10_OPENING else self.est_close
        reading = self._pos_reading
        est.finish(self.t, self._piston(reading), self.channels["position"].sample_ok,
                   self.twin.absorbed)
        self._push_parameters()
        rec = self._stroke
        self._stroke = None
        if rec is None:
            return
        m = self.model
        dx = abs(self.plant.x - rec.x0)
        displaced = abs(self.plant.displaced - rec.disp0)
        duration = self.t - rec.t_start
        rec.t_end = self.t
        rec.end_state = new.name
        rec.plant_end = math.degrees(m.kin.angle(self.plant.x))
        rec.twin_end = self.twin.angle_deg
        rec.sensor_end = reading
        rec.feedback_end = self.feedback()
        rec.feedback_source = self.channels["position"].source.name.lower()
        if displaced > 0.0 and duration > 0.0:
            ref = m.disp * self.twin.omega_ref * duration
            rec.eta_true_rated = 1.0 - (self.plant.leaked - rec.leak0) / ref
            rec.eta_true_stroke = m.area * dx / displaced
        rec.eta_estimate = est.eta
        rec.eta_variance = est.variance
        self.strokes.append(rec)
