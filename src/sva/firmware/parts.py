"""Construction of the firmware's redundancy channels and estimators from the configuration."""

from __future__ import annotations

import math
from typing import Any

from sva.config.schema import RPM, ActuatorConfig
from sva.redundancy.detectors import OutOfRangeDetector, StuckAtDetector
from sva.redundancy.manager import FLAG_RANGE, FLAG_STUCK, SensorChannel
from sva.twin.estimators import EfficiencyEstimator, FrictionEstimator, displacement_sigma
from sva.twin.model import DigitalTwin
from sva.twin.wear import StepTest, wear_process_noise


def position_band(cfg: ActuatorConfig) -> tuple[float, float]:
    """Plausible position readings (deg): the mechanical stops widened by the range margin."""
    kin, d = cfg.plant.kinematics, cfg.detector
    return kin.angle_min_deg - d.range_margin_deg, kin.angle_max_deg + d.range_margin_deg


def build_channels(cfg: ActuatorConfig) -> dict[str, SensorChannel]:
    """Stuck-at and out-of-range detection for the position and the torque sensor."""
    d = cfg.detector
    pos_q = cfg.sensors.position.quantum
    tq_q = cfg.sensors.torque.quantum
    lo, hi = position_band(cfg)
    return {
        "position": SensorChannel("position", [
            ("stuck", FLAG_STUCK, StuckAtDetector(
                d.stuck_window, max(d.stuck_threshold_deg, 2.0 * pos_q),
                min_motion=d.stuck_min_motion_deg, follow_ratio=d.stuck_follow_ratio)),
            ("range", FLAG_RANGE, OutOfRangeDetector(lo, hi, d.range_debounce)),
        ], d.recovery_time),
        "torque": SensorChannel("torque", [
            ("stuck", FLAG_STUCK, StuckAtDetector(
                d.stuck_window, max(d.stuck_torque_threshold, 2.0 * tq_q),
                follow_ratio=d.stuck_follow_ratio)),
            ("range", FLAG_RANGE, OutOfRangeDetector(-d.torque_valid_abs, d.torque_valid_abs,
                                                     d.range_debounce)),
        ], d.recovery_time),
    }


def build_estimators(cfg: ActuatorConfig, twin: DigitalTwin
                     ) -> tuple[EfficiencyEstimator, EfficiencyEstimator, FrictionEstimator]:
    """The open and close efficiency filters and the friction filter (paper eq. 7-13)."""
    e = cfg.estimator
    pos = cfg.sensors.position
    sigma_dx = displacement_sigma(pos.noise_std, pos.quantum, twin.kin.arm(0.05))
    # The step test looks at windows away from the seats only (EfficiencyEstimator).
    zone = (twin.kin.position(math.radians(e.steady_min_deg)),
            twin.kin.position(math.radians(e.steady_max_deg)))
    common: dict[str, Any] = dict(
        window=e.window, min_window=e.min_window, disp=twin.disp, area=twin.area,
        omega_ref=twin.omega_ref, sigma_dx=sigma_dx, gate=e.innovation_gate, step_zone=zone)
    q = max(e.eta_q, wear_process_noise(e.eta_wear_per_stroke, e.window,
                                        nominal_stroke_time(cfg, twin)))
    est_open = EfficiencyEstimator(cfg.twin.eta_open_init, e.eta_var_init, q, e.eta_r_floor,
                                   step_test=StepTest(e.eta_step_sigmas, e.eta_step_windows),
                                   name="eta open", **common)
    est_close = EfficiencyEstimator(cfg.twin.eta_close_init, e.eta_var_init, q, e.eta_r_floor,
                                    step_test=StepTest(e.eta_step_sigmas, e.eta_step_windows),
                                    name="eta close", **common)
    est_friction = FrictionEstimator(
        cfg.twin.coulomb_init, cfg.twin.process_torque_init, e.friction_var_init, e.friction_q,
        e.friction_r_floor, window=e.window, sigma_torque=cfg.sensors.torque.noise_std,
        gate=e.innovation_gate, seat0=twin.seat_torque)
    return est_open, est_close, est_friction


def nominal_stroke_time(cfg: ActuatorConfig, twin: DigitalTwin) -> float:
    """s for a full stroke at the maximum speed with the twin's initial (design) efficiency:
    the time scale of the wear rate's process noise (a real stroke is a little longer)."""
    c = cfg.controller
    travel = abs(twin.kin.position(math.radians(c.open_target_deg))
                 - twin.kin.position(math.radians(c.close_target_deg)))
    flow = twin.disp * c.max_speed_rpm * RPM * min(cfg.twin.eta_open_init,
                                                    cfg.twin.eta_close_init)
    return twin.area * travel / flow
