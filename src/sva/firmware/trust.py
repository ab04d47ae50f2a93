"""What the firmware knows about its own twin's accuracy, and what it can take back.

:class:`TwinUncertainty` is the standard deviation of the twin's position error since the twin
was last anchored to a vouched sensor (or to a mechanical stop). The error is systematic, one
draw per stroke, growing with the path travelled: a volumetric-efficiency error of
``sigma_eta / eta`` moves the twin that fraction of the path away from the valve, and the model
has an error of its own (``twin_model_error``, a fraction of the path). The increments are
added linearly (fully correlated: the conservative choice for one filter's error over a
stroke).

:class:`AnchorRecord` keeps the twin as it was before an anchoring, so that a fault detected
after the fact can undo an anchoring made to the faulty sensor.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Final, NamedTuple, TypeVar

from sva.config.schema import BAR, RAD_TO_DEG, RPM, ActuatorConfig
from sva.firmware.io import Readings
from sva.firmware.parts import sensor_sigma
from sva.redundancy.detectors import Observation, Verdict
from sva.redundancy.manager import RedundancyEvent, SensorChannel
from sva.redundancy.residual import RestCusum, TwinAgreement
from sva.twin.estimators import EfficiencyEstimator, FrictionEstimator
from sva.twin.model import DigitalTwin

log = logging.getLogger(__name__)

_D = TypeVar("_D")


#: The position tests that a change of the plant (a leak) trips as well as a drifting sensor
#: (disagreement with the twin's level or rate, the efficiency step test): in motion they only
#: make the sensor suspect, and the next rest decides which it was.
PLANT_OR_SENSOR = frozenset({"twin", "rate", "step"})
#: Detectors whose faults are gross (0 V, stuck): no offset to remember after them.
_GROSS = frozenset({"range", "stuck"})
#: Read every period (Final: a compiled build keeps them in C statics, not the module's dict).
_INF: Final = math.inf
_FAULT: Final = Verdict.FAULT


class TwinUncertainty:
    """Std (deg) of the twin's position error since its last anchoring."""

    def __init__(self, model_error: float) -> None:
        self.model_error = model_error
        self.anchor_sigma = math.inf  # not anchored yet
        self.error = 0.0  # deg, accumulated since the anchoring

    @property
    def sigma(self) -> float:
        return math.hypot(self.anchor_sigma, self.error)

    def anchor(self, sigma: float) -> None:
        """Anchored to a position known with std ``sigma`` (deg)."""
        self.anchor_sigma = sigma
        self.error = 0.0

    def lose(self) -> None:
        """The twin's motion is not modelled well enough to be compared (spring closure)."""
        self.anchor_sigma = math.inf

    def advance(self, path_deg: float, relative_sigma: float) -> None:
        """The twin moved ``path_deg`` with a flow model of relative std ``relative_sigma``."""
        if path_deg:
            self.error += abs(path_deg) * math.hypot(relative_sigma, self.model_error)

    def start_motion(self, sigma: float) -> None:
        """A start of motion: the twin's timing of compression and breakaway is off by about
        ``sigma`` (deg) of travel, once per stroke."""
        self.error += sigma

    def state(self) -> tuple[float, float]:
        return self.anchor_sigma, self.error

    def restore(self, state: tuple[float, float]) -> None:
        self.anchor_sigma, self.error = state


class AnchorRecord(NamedTuple):
    """The twin just before an anchoring."""

    t: float
    x: float  # m, the twin's piston position
    uncertainty: tuple[float, float]
    open_loop_strokes: int


class Trust:
    """The firmware's redundancy layer: both sensors' channels, what the twin's accuracy is,
    when a sensor may re-anchor the twin, and what a late-found fault takes back.

    Rules (issue: a sensor is vouched for only by positive evidence):
    * a sample reaches an estimator only when no detector objects or is still unsure;
    * the twin is anchored at rest, once per rest, to the sensor's settled level, and only
      after every detector has vouched for the sensor for ``detector.trust_window``;
    * when a fault is declared, everything its samples fed since its estimated onset is
      undone: the estimators' updates (rolled back to their checkpoints) and an anchoring.
    """

    def __init__(self, cfg: ActuatorConfig, twin: DigitalTwin, channels: dict[str, SensorChannel],
                 estimators: tuple[EfficiencyEstimator, EfficiencyEstimator, FrictionEstimator],
                 push_parameters: Callable[[], None]) -> None:
        self.config = cfg
        # The configuration's values read every period, as plain attributes (a compiled
        # build reads those directly; the configuration's dataclasses stay Python). None of
        # them is a live setting (Firmware.update_settings): they stay what they are.
        det, est = cfg.detector, cfg.estimator
        self._stall_dp = cfg.controller.stall_dp_bar
        self._torque_error = det.twin_torque_error_nm
        self._agreement_sigmas = det.agreement_sigmas
        self._rate_error = det.twin_rate_error
        self._settle_time = est.settle_time
        self._min_speed = est.min_speed_rpm * RPM
        self._steady_min, self._steady_max = est.steady_min_deg, est.steady_max_deg
        self.twin = twin
        self.channels = channels
        # The detectors the trust rules talk to, found once (they are consulted every period).
        self._agreements = {name: _find(ch, TwinAgreement) for name, ch in channels.items()}
        self._rest = _find(channels["position"], RestCusum)
        self._pos_ch, self._tq_ch = channels["position"], channels["torque"]
        #: Each channel with its twin-agreement test, whose vouching limit update() resets.
        self._vouching = ((self._pos_ch, self._agreements["position"]),
                          (self._tq_ch, self._agreements["torque"]))
        self._hydraulic_sigma = (math.nan, math.nan, 0.0)  # (arm, model error) -> sigma
        self.est_open, self.est_close, self.est_friction = estimators
        self._push = push_parameters
        self.uncertainty = TwinUncertainty(cfg.detector.twin_model_error)
        self.sigma_position = sensor_sigma(cfg.sensors.position)
        self._sigma_p = sensor_sigma(cfg.sensors.pressure)
        self.open_loop_strokes = 0  # strokes since the twin was last anchored to the sensor
        self.last_stroke_start = 0.0
        self._unc_path = 0.0
        self._stuck_ref = 0.0
        self._last_path = 0.0
        self._vouched_since: float | None = None
        self._rest_anchored = False
        self._last_anchor: AnchorRecord | None = None
        #: Rollbacks made when a fault was found late: (t, sensor, estimator updates undone,
        #: anchoring undone).
        self.undone: list[tuple[float, str, int, bool]] = []
        #: Onset of a position fault seen only as a disagreement with the twin in motion: the
        #: sensor drifts, or the plant changed (a leak) and the twin is the one that is wrong.
        #: Until the next rest decides, the sensor is substituted but still feeds the
        #: estimators (provisionally: a confirmed fault rolls them back to this onset).
        self.suspect_onset: float | None = None
        #: Faults taken back because the plant, not the sensor, had changed: their times.
        self.plant_changes: list[float] = []

    def track(self) -> None:
        """The twin moved since the last period: its error grows with the path."""
        path = self.twin.path_deg
        moved, self._unc_path = path - self._unc_path, path
        if moved:
            est = self.est_open if moved > 0.0 else self.est_close
            self.uncertainty.advance(moved, math.sqrt(max(est.variance, 0.0)) / est.eta)

    def hydraulic_torque(self, r: Readings) -> tuple[float, float]:
        """The stem torque the measured chamber pressures give through the twin's cylinder and
        kinematics modules, and its std: what the torque sensor must agree with. It holds
        everywhere, seats, stalls and jams included, because it measures the same physical
        torque (the load model does not know a jam)."""
        twin = self.twin
        arm = twin.kin.arm(twin.x)
        area = twin.area
        torque = area * (r.p_a - r.p_b) * BAR * arm
        # The std depends on the arm only (constant for a rack and pinion): kept per arm.
        error = self._torque_error
        last_arm, last_error, sigma = self._hydraulic_sigma
        if arm != last_arm or error != last_error:
            sigma = math.hypot(area * arm * BAR * math.sqrt(2.0) * self._sigma_p, error)
            self._hydraulic_sigma = (arm, error, sigma)
        return torque, sigma

    def twin_rate_sigma(self, r: Readings, twin_deg: float, torque_gap: float,
                        torque_sigma: float, at_rest: bool) -> float:
        """Std (deg/s) of the twin's rate error now, or inf where its rate is not to be
        compared with the sensor's: at rest, at a start of motion (compression and breakaway
        are timed to a period or two), at the slowest speeds, near the ends of travel (where
        the valve runs onto its seat and stop: a few hundredths of a degree of timing there
        are a large rate error at the approach speed), before its efficiency for this
        direction has learned a whole stroke, and whenever the measured pressures say the load
        is not what the twin models (a jam slowing the valve is not a sensor drifting)."""
        speed = self.twin.speed * RAD_TO_DEG
        if at_rest or speed == 0.0 or r.t - self.last_stroke_start < self._settle_time \
                or abs(r.motor_speed) < self._min_speed \
                or not self._steady_min <= twin_deg <= self._steady_max:
            return _INF
        est = self.est_open if speed > 0.0 else self.est_close
        if not est.trained or abs(torque_gap) > self._agreement_sigmas * torque_sigma:
            return _INF
        rel = math.sqrt(max(est.variance, 0.0)) / est.eta
        return abs(speed) * math.hypot(rel, self._rate_error)

    def update(self, r: Readings, dt: float, twin_deg: float, twin_torque: float,
               at_rest: bool) -> tuple[float, float]:
        """Both channels' verdicts; returns the position feedback and the reported torque."""
        pos_ch, tq_ch = self._pos_ch, self._tq_ch
        # The stuck detector compares the sensor's motion with the twin's modelled motion, but
        # not while the pressures say the valve is stalled: a jammed valve is not a sensor fault.
        path = self.twin.path_deg
        if abs(r.p_a - r.p_b) < self._stall_dp:
            self._stuck_ref += path - self._last_path
        self._last_path = path
        t = r.t
        hydraulic, hydraulic_sigma = self.hydraulic_torque(r)
        rate_sigma = self.twin_rate_sigma(r, twin_deg, twin_torque - hydraulic, hydraulic_sigma,
                                          at_rest)
        # Every period: the tuple's own constructor with every field in order (a NamedTuple's
        # is a Python function, an interpreted call even from compiled code).
        feedback = pos_ch.update(tuple.__new__(Observation, (
            t, r.position, self._stuck_ref, twin_deg, self.uncertainty.sigma, at_rest, True,
            rate_sigma)), dt)
        torque = tq_ch.update(tuple.__new__(Observation, (
            t, r.torque, twin_torque, hydraulic, hydraulic_sigma, at_rest, True, _INF)), dt)
        event = pos_ch.new_fault
        if event is not None:
            self._limit_vouching(pos_ch, event, r.position - twin_deg)
        if tq_ch.new_fault is not None:
            self._limit_vouching(tq_ch, tq_ch.new_fault, r.torque - hydraulic)
        for ch, agreement in self._vouching:
            if not ch.faulty:  # healthy (the common case): no offset to remember
                agreement.vouch_limit = _INF
                continue
            block = self.config.detector.roughness_block
            since = ch.events[-1].t if ch.events else t
            still_rough = ch.verdicts.get("noise") == _FAULT and t - since > 1.5 * block
            if ch.tripped & _GROSS or still_rough:
                # The fault turned out gross: 0 V, stuck, or a noise burst (it trips the rest
                # and twin tests a block before the roughness test, and stays rough; the jump
                # of a bias step is rough for one block only): no offset to remember.
                agreement.vouch_limit = math.inf
        step = self.est_open.pending_step or self.est_close.pending_step
        if event is None and step is not None and self.suspect_onset is None \
                and not pos_ch.faulty:
            # An efficiency step in motion: a leak, or this sensor drifting. Substitute it
            # (the twin, not adapted, is right if the sensor drifts) and decide at rest.
            event = pos_ch.declare(t, "step", step[0])
            if event is not None:
                self.suspect_onset = step[0]
                pos_ch.hold = True
                log.warning("t=%.2f efficiency step in motion: the plant, or the position "
                            "sensor drifting? (decided at rest)", t)
            event = None
        in_motion_only = event is not None and set(event.detectors) <= PLANT_OR_SENSOR
        if event is not None and in_motion_only and not at_rest:
            self.suspect_onset = event.t if event.onset is None else event.onset
            pos_ch.hold = True
            log.warning("t=%.2f position disagrees with the twin in motion: sensor or plant? "
                        "(decided at rest)", t)
        elif event is not None:
            self.undo_after("position", event)
        elif self.suspect_onset is not None and pos_ch.tripped - PLANT_OR_SENSOR:
            # Another detector objects too (e.g. the reading drifts at rest): a sensor fault.
            self.undo_after("position", RedundancyEvent(
                t, "position", "fault", tuple(sorted(pos_ch.tripped)), self.suspect_onset))
        if tq_ch.new_fault is not None:
            self.undo_after("torque", tq_ch.new_fault)
        return feedback, torque

    def _agreement(self, ch: SensorChannel) -> TwinAgreement:
        return self._agreements[ch.name]

    def _limit_vouching(self, ch: SensorChannel, event: RedundancyEvent, residual: float
                        ) -> None:
        """An offset fault (a bias, a drift) of size |residual| can be told apart later only by
        a twin still more precise than that: the sensor is vouched for again only while the
        twin's error is below |residual| / vouch_sigmas (never re-anchor to a sensor that is
        still biased by an amount the twin can no longer see). Gross faults (0 V, stuck,
        noise) have no such limit: their signature is not an offset."""
        if {"range", "stuck", "noise"} & set(event.detectors):
            return
        det = self._agreement(ch)
        det.vouch_limit = max(abs(residual), 1e-9) / det.vouch_sigmas

    def position_usable(self) -> bool:
        """May the position reading feed the estimators? Vouched for, or suspected only of
        disagreeing with a twin that may be the one that is wrong (provisionally)."""
        ch = self.channels["position"]
        return ch.sample_ok or (self.suspect_onset is not None
                                and ch.vouched_except(*PLANT_OR_SENSOR))

    def undo_after(self, sensor: str, event: RedundancyEvent) -> None:
        """The fault began at ``event.onset``: what its samples fed since is taken back."""
        onset = event.t if event.onset is None else event.onset
        reanchored = False
        if sensor == "position":
            if self.suspect_onset is not None:
                onset = min(onset, self.suspect_onset)
                self.suspect_onset = None
            self.channels["position"].hold = False
            self.est_open.reject_step()
            self.est_close.reject_step()
            rest = self.rest_detector()
            if "rest" in event.detectors and \
                    onset <= rest.ready_at + self.config.controller.period:
                # The reading was already moving when the rest began: the fault started in
                # the stroke before, where an adapting twin could not tell it from the plant.
                onset = min(onset, self.last_stroke_start)
            undone = self.est_open.rollback(onset) + self.est_close.rollback(onset)
            anchor = self._last_anchor
            if anchor is not None and anchor.t > onset:
                self.twin.x = anchor.x
                self.uncertainty.restore(anchor.uncertainty)
                self.open_loop_strokes = anchor.open_loop_strokes
                self._last_anchor = None
                reanchored = True
        else:
            undone = self.est_friction.rollback(onset)
        if undone:
            self._push()
        self.undone.append((event.t, sensor, undone, reanchored))
        log.warning("t=%.2f %s sensor faulty (%s, onset %.2f): %d estimator update(s)%s "
                    "undone", event.t, sensor, ",".join(event.detectors), onset, undone,
                    " and the twin's anchoring" if reanchored else "")

    def anchor_at_rest(self, r: Readings, at_rest: bool) -> None:
        """Digital shadow: at rest, once per rest, the twin is anchored to the sensor's settled
        level after the sensor has been vouched for the trust window."""
        pos_ch = self.channels["position"]
        if not at_rest:
            self._rest_anchored = False
            self._vouched_since = None
            return
        if self.suspect_onset is not None:
            self._decide_suspect(r)
            return
        if not pos_ch.sample_ok:
            self._vouched_since = None
            return
        if self._vouched_since is None:
            self._vouched_since = r.t
        rest = self.rest_detector()
        if self._rest_anchored or rest.reference is None or \
                r.t - self._vouched_since < self.config.detector.trust_window:
            return
        self._last_anchor = AnchorRecord(r.t, self.twin.x, self.uncertainty.state(),
                                         self.open_loop_strokes)
        self.twin.anchor(rest.reference)
        self.uncertainty.anchor(self.sigma_position / math.sqrt(rest.n_ref))
        self.open_loop_strokes = 0
        self._rest_anchored = True

    def _decide_suspect(self, r: Readings) -> None:
        """At rest a drifting sensor keeps drifting (the rest CUSUM sees it); a sensor that
        stays put while every other detector vouches for it was right, and the twin was wrong:
        the plant changed. Then the twin is re-anchored, the fault taken back and the
        provisional estimates kept (the estimators' step test sees the change)."""
        pos_ch = self.channels["position"]
        rest = self.rest_detector()
        if rest.reference is None or not pos_ch.vouched_except(*PLANT_OR_SENSOR):
            self._vouched_since = None
            return
        if self._vouched_since is None:
            self._vouched_since = r.t
        if r.t - self._vouched_since < self.config.detector.trust_window:
            return
        log.warning("t=%.2f position sensor steady at rest: the twin was wrong (the plant "
                    "changed); re-anchored, fault taken back", r.t)
        self.twin.anchor(rest.reference)
        self.uncertainty.anchor(self.sigma_position / math.sqrt(rest.n_ref))
        self.open_loop_strokes = 0
        self._rest_anchored = True
        self.suspect_onset = None
        self.plant_changes.append(r.t)
        pos_ch.hold = False
        pos_ch.exonerate(r.t, "plant-change")
        if self.est_open.accept_step() + self.est_close.accept_step():
            self._push()

    def rest_detector(self) -> RestCusum:
        return self._rest


def _find(ch: SensorChannel, kind: type[_D]) -> _D:
    for _, _, det in ch.detectors:
        if isinstance(det, kind):
            return det
    raise LookupError(f"{ch.name}: no {kind.__name__}")
