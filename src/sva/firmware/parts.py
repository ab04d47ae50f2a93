"""Construction of the firmware's redundancy channels and estimators from the configuration."""

from __future__ import annotations

import math
from typing import Any

from sva.config.schema import BAR, RPM, ActuatorConfig, SensorParams
from sva.plant.kinematics import Kinematics
from sva.redundancy.detectors import OutOfRangeDetector, StuckAtDetector
from sva.redundancy.manager import (
    FLAG_NOISY,
    FLAG_RANGE,
    FLAG_RESIDUAL,
    FLAG_STUCK,
    Detector,
    SensorChannel,
)
from sva.redundancy.residual import (
    RestCusum,
    RoughnessDetector,
    TwinAgreement,
    TwinRate,
    flat_line_threshold,
    samples_per_false_alarm,
)
from sva.twin.estimators import EfficiencyEstimator, FrictionEstimator, displacement_sigma
from sva.twin.model import DigitalTwin
from sva.twin.wear import StepTest, wear_process_noise


def position_band(cfg: ActuatorConfig) -> tuple[float, float]:
    """Plausible position readings (deg): the mechanical stops widened by the range margin."""
    kin, d = cfg.plant.kinematics, cfg.detector
    return kin.angle_min_deg - d.range_margin_deg, kin.angle_max_deg + d.range_margin_deg


def sensor_sigma(p: SensorParams) -> float:
    """Std of a reading: white noise and the ADC's quantisation (q^2 / 12)."""
    return math.sqrt(p.noise_std**2 + p.quantum**2 / 12.0)


def residual_detectors(cfg: ActuatorConfig, p: SensorParams, *, reference_sigma: float = 0.0
                       ) -> list[tuple[str, int, Detector]]:
    """Rest stationarity, agreement with the twin and roughness, designed for the configured
    false-alarm rate and the sensor's noise (see sva.redundancy.residual).

    ``reference_sigma`` > 0: the roughness test runs on the residual against a reference
    that follows every fast change of the true value (the torque from the measured
    pressures), whose own noise it adds."""
    d = cfg.detector
    dt = cfg.controller.period
    sigma = sensor_sigma(p)
    rough_sigma = math.hypot(sigma, reference_sigma)
    arl0 = samples_per_false_alarm(d.false_alarms_per_hour, dt)
    block = max(3, round(d.roughness_block / dt))
    return [
        ("rest", FLAG_RESIDUAL, RestCusum(sigma, max(2, round(d.rest_reference_time / dt)),
                                          d.cusum_k, arl0)),
        ("twin", FLAG_RESIDUAL, TwinAgreement(sigma, max(1, round(d.agreement_window / dt)),
                                              d.agreement_sigmas, d.agreement_vouch_sigmas)),
        ("noise", FLAG_NOISY, RoughnessDetector(
            rough_sigma, block, d.false_alarms_per_hour * block * dt / 3600.0,
            on_residual=reference_sigma > 0.0)),
    ]


def hydraulic_torque_sigma(cfg: ActuatorConfig) -> float:
    """Std (N m) of the stem torque computed from two chamber pressure readings (the noise
    part; the model part is ``detector.twin_torque_error_nm``)."""
    cyl = cfg.plant.cylinder
    kin = Kinematics.from_params(cfg.plant.kinematics, cyl)
    arm = max(kin.arm(x) for x in (0.0, 0.5 * cyl.stroke, cyl.stroke))  # the largest arm
    return cyl.area * arm * BAR * math.sqrt(2.0) * sensor_sigma(cfg.sensors.pressure)


def stuck_position_threshold(cfg: ActuatorConfig) -> float:
    """deg: the configured flat-line range, or the one the false-alarm rate gives."""
    d = cfg.detector
    if d.stuck_threshold_deg is not None:
        return d.stuck_threshold_deg
    dt = cfg.controller.period
    n = max(2, round(d.stuck_window / dt) + 1)
    w = flat_line_threshold(n, d.false_alarms_per_hour, dt)
    return w * sensor_sigma(cfg.sensors.position)


def build_channels(cfg: ActuatorConfig) -> dict[str, SensorChannel]:
    """Stuck-at, out-of-range and residual detection for the position and the torque sensor."""
    d = cfg.detector
    pos_q = cfg.sensors.position.quantum
    tq_q = cfg.sensors.torque.quantum
    lo, hi = position_band(cfg)
    return {
        "position": SensorChannel("position", [
            ("stuck", FLAG_STUCK, StuckAtDetector(
                d.stuck_window, max(stuck_position_threshold(cfg), 2.0 * pos_q),
                min_motion=d.stuck_min_motion_deg, follow_ratio=d.stuck_follow_ratio)),
            ("range", FLAG_RANGE, OutOfRangeDetector(lo, hi, d.range_debounce)),
            *residual_detectors(cfg, cfg.sensors.position),
            ("rate", FLAG_RESIDUAL, TwinRate(
                sensor_sigma(cfg.sensors.position),
                tuple(max(3, round(w / cfg.controller.period))
                      for w in (d.rate_window, d.rate_long_window)),
                cfg.controller.period, d.agreement_sigmas)),
        ], d.recovery_time),
        "torque": SensorChannel("torque", [
            ("stuck", FLAG_STUCK, StuckAtDetector(
                d.stuck_window, max(d.stuck_torque_threshold, 2.0 * tq_q),
                follow_ratio=d.stuck_follow_ratio)),
            ("range", FLAG_RANGE, OutOfRangeDetector(-d.torque_valid_abs, d.torque_valid_abs,
                                                     d.range_debounce)),
            *residual_detectors(cfg, cfg.sensors.torque,
                                reference_sigma=hydraulic_torque_sigma(cfg)),
        ], d.recovery_time),
    }


def build_estimators(cfg: ActuatorConfig, twin: DigitalTwin
                     ) -> tuple[EfficiencyEstimator, EfficiencyEstimator, FrictionEstimator]:
    """The open and close efficiency filters and the friction filter (paper eq. 7-13)."""
    e = cfg.estimator
    pos = cfg.sensors.position
    sigma_dx = displacement_sigma(pos.noise_std, pos.quantum, twin.kin.arm(0.05))
    # Away from the seats (EfficiencyEstimator: the step test and the full window weight).
    zone = (twin.kin.position(math.radians(e.steady_min_deg)),
            twin.kin.position(math.radians(e.steady_max_deg)))
    common: dict[str, Any] = dict(
        window=e.window, min_window=e.min_window, disp=twin.disp, area=twin.area,
        omega_ref=twin.omega_ref, sigma_dx=sigma_dx, gate=e.innovation_gate, zone=zone,
        seat_window_var=e.eta_seat_window_sigma ** 2)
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
