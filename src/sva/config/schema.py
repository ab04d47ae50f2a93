"""Typed, validated configuration of the actuator: every physical number lives here, once.

Units are SI unless a field name says otherwise (``_deg``, ``_rpm``, ``_bar``, ``_cm3``, ``_ms``).
All dataclasses are frozen; ``validate`` runs in ``__post_init__`` so an invalid object can never
exist.  YAML files are loaded with :mod:`sva.config.loader`, which reports the key and the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final, Literal

# Literals, and Final: a compiled module (the mypyc build) folds them into its code as
# constants instead of looking them up on this module every period. Each is the double its
# expression gives (tests/config/test_units.py), so the results are the same to the bit.
RPM: Final = 0.10471975511965977  # rad/s per rpm: 2 pi / 60
BAR: Final = 1.0e5  # Pa per bar
#: deg per rad and rad per deg: ``x * RAD_TO_DEG`` is ``math.degrees(x)`` exactly (CPython
#: multiplies by the same double), without a call through the math module.
RAD_TO_DEG: Final = 57.29577951308232  # 180 / pi
DEG_TO_RAD: Final = 0.017453292519943295  # pi / 180


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0.0:
            raise ValueError(f"{name} must be > 0 (got {value!r})")


def _non_negative(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if value < 0.0:
            raise ValueError(f"{name} must be >= 0 (got {value!r})")


def _fraction(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not 0.0 < value <= 1.0:
            raise ValueError(f"{name} must be in (0, 1] (got {value!r})")


@dataclass(frozen=True, slots=True)
class StatedRange:
    """A closed range a document states for a key (the live settings' objects in the EDS and
    docs/object-dictionary.md): the configuration refuses what the object would refuse."""

    lo: float
    hi: float
    unit: str
    source: str

    def check(self, name: str, value: float) -> None:
        if not self.lo <= value <= self.hi:
            raise ValueError(f"{name} must be in {self.lo:g}..{self.hi:g}{self.unit} "
                             f"(got {value!r}; {self.source})")


_OD = "the range of the object {} in the EDS, docs/object-dictionary.md"
#: ``section.key`` -> its stated range, in the configuration's units (the objects hold
#: milliseconds where the configuration has seconds); tests/config checks them against the EDS.
STATED_RANGES: dict[str, StatedRange] = {
    "controller.max_speed_rpm": StatedRange(100.0, 3000.0, " rpm", _OD.format("Sva.MAX_SPEED_RPM")),
    "controller.eos_tolerance_deg": StatedRange(0.05, 5.0, " deg",
                                                _OD.format("Sva.EOS_TOLERANCE_DEG")),
    "controller.stroke_timeout": StatedRange(5.0, 600.0, " s", _OD.format("Sva.STROKE_TIMEOUT_S")),
    "detector.stuck_window": StatedRange(0.02, 5.0, " s", _OD.format("Sva.STUCK_WINDOW_MS")),
    "detector.recovery_time": StatedRange(0.1, 600.0, " s", _OD.format("Sva.RECOVERY_TIME_MS")),
    "detector.range_debounce": StatedRange(1, 50, " samples", _OD.format("Sva.RANGE_DEBOUNCE")),
    "sensors.*.adc_bits": StatedRange(4, 24, " bits", "the ADC of every sensor"),
}


def _stated(obj: object, section: str) -> None:
    """Check every field of ``obj`` that has a stated range under ``section``."""
    for path, rng in STATED_RANGES.items():
        head, _, name = path.rpartition(".")
        if head == section:
            rng.check(name, getattr(obj, name))


# --------------------------------------------------------------------------------------------
# Plant (the "Real Twin")
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MotorParams:
    """PMSM with its speed loop: first-order speed response, speed and torque limits."""

    time_constant: float = 0.05  # s, speed-loop response
    max_speed_rpm: float = 3000.0
    torque_constant: float = 0.2  # Nm/A
    inertia: float = 2.0e-4  # kg m^2, motor + pump rotor
    viscous: float = 1.0e-5  # Nm/(rad/s)

    def __post_init__(self) -> None:
        _positive(self, "time_constant", "max_speed_rpm", "torque_constant", "inertia")
        _non_negative(self, "viscous")


@dataclass(frozen=True, slots=True)
class PumpParams:
    """Fixed-displacement bidirectional pump P1 with laminar internal leakage.

    Delivered flow ``Q = D*omega - G_leak*dp``: the volumetric efficiency falls with pressure and
    rises with speed.  ``G_leak`` is set so that the efficiency is ``eta_ref`` at ``dp_ref_bar`` and
    ``speed_ref_rpm`` (the paper's 87.7 % at the scenario-1 opening load).  ``eta_ref_close``, if
    set, gives the pump turning in the closing direction its own leakage (a worn port plate
    or a check valve leaking one way); unset, both directions share ``G_leak``.  ``coupled``
    false is a broken shaft coupling: the motor turns, the pump does not.
    """

    displacement_cm3: float = 0.25  # cm^3/rev
    eta_ref: float = 0.877
    dp_ref_bar: float = 29.2
    speed_ref_rpm: float = 3000.0
    eta_hm: float = 0.9  # hydro-mechanical efficiency (motor torque only)
    eta_ref_close: float | None = None  # None: the closing direction leaks as the opening one
    coupled: bool = True  # false: broken motor-pump coupling (a fault; no flow)

    def __post_init__(self) -> None:
        _positive(self, "displacement_cm3", "dp_ref_bar", "speed_ref_rpm")
        _fraction(self, "eta_ref", "eta_hm")
        if self.eta_ref_close is not None:
            _fraction(self, "eta_ref_close")

    @property
    def displacement(self) -> float:
        """D in m^3/rad."""
        return self.displacement_cm3 * 1e-6 / (2.0 * math.pi)

    @property
    def leak_conductance(self) -> float:
        """G_leak in m^3/(s Pa)."""
        return (1.0 - self.eta_ref) * self.displacement * self.speed_ref_rpm * RPM / (
            self.dp_ref_bar * BAR)

    @property
    def leak_conductance_close(self) -> float:
        """G_leak while the pump turns in the closing direction, m^3/(s Pa)."""
        if self.eta_ref_close is None:
            return self.leak_conductance
        return (1.0 - self.eta_ref_close) * self.displacement * self.speed_ref_rpm * RPM / (
            self.dp_ref_bar * BAR)


@dataclass(frozen=True, slots=True)
class CylinderParams:
    """Double-acting cylinder A1 (equal areas) and its chamber/line volumes."""

    area: float = 1.0e-3  # m^2
    stroke: float = 0.1  # m, between the mechanical end stops
    dead_volume: float = 1.0e-4  # m^3 per chamber (lines, ~0.1 l)
    bulk_modulus: float = 1.4e9  # Pa
    piston_mass: float = 3.0  # kg, piston + rack
    viscous: float = 200.0  # N/(m/s), seals

    def __post_init__(self) -> None:
        _positive(self, "area", "stroke", "dead_volume", "bulk_modulus", "piston_mass")
        _non_negative(self, "viscous")


@dataclass(frozen=True, slots=True)
class KinematicsParams:
    """Linear-to-rotary conversion and the valve travel.

    ``angle_min_deg``/``angle_max_deg`` are the mechanical stops at the ends of the cylinder
    stroke; the valve's own travel (0 closed .. 90 open) lies inside them.
    """

    kind: Literal["rack_pinion", "scotch_yoke"] = "rack_pinion"
    angle_min_deg: float = -1.0
    angle_max_deg: float = 91.0
    valve_inertia: float = 0.05  # kg m^2, stem + ball

    def __post_init__(self) -> None:
        if not self.angle_max_deg > self.angle_min_deg:
            raise ValueError("angle_max_deg must be > angle_min_deg")
        if self.kind == "scotch_yoke" and self.angle_max_deg - self.angle_min_deg >= 150.0:
            raise ValueError("scotch_yoke travel must be < 150 deg")
        _positive(self, "valve_inertia")


@dataclass(frozen=True, slots=True)
class LoadParams:
    """Resistive torque of the process valve (positive process torque tends to close)."""

    coulomb: float = 150.0  # Nm, running friction
    viscous: float = 20.0  # Nm/(rad/s)
    breakaway_ratio: float = 1.3  # static / running friction after a long rest
    dwell_time_constant: float = 0.5  # s: static friction grows with time at rest
    seat_factor: float = 0.5  # extra friction at the seats, fraction of coulomb
    seat_width_deg: float = 5.0  # the seat effect fades to zero over this many degrees
    process_torque: float = 30.0  # Nm, constant, towards closed

    def __post_init__(self) -> None:
        _non_negative(self, "coulomb", "viscous", "seat_factor")
        _positive(self, "seat_width_deg", "dwell_time_constant")
        if self.breakaway_ratio < 1.0:
            raise ValueError("breakaway_ratio must be >= 1")


@dataclass(frozen=True, slots=True)
class FailSafeParams:
    """Spring package, its cylinder, the ESD vent and the damping orifice."""

    spring_area: float = 2.0e-3  # m^2
    spring_stroke: float = 0.055  # m
    spring_force_min: float = 10000.0  # N, at the relaxed end stop
    spring_force_max: float = 16000.0  # N, fully compressed
    dead_volume: float = 2.0e-5  # m^3
    orifice_area: float = 4.0e-7  # m^2, damping orifice (ESD closing speed)
    orifice_cd: float = 0.7
    orifice_transition_bar: float = 1.0  # laminar below this
    vent_conductance: float = 1.0e-9  # m^3/(s Pa), ESD vent of the opening chamber
    preload_margin_bar: float = 3.0  # spring considered preloaded above p(full) + margin
    oil_density: float = 870.0  # kg/m^3

    def __post_init__(self) -> None:
        _positive(self, "spring_area", "spring_stroke", "spring_force_min", "dead_volume",
                  "orifice_area", "orifice_cd", "orifice_transition_bar", "vent_conductance",
                  "oil_density")
        if self.spring_force_max <= self.spring_force_min:
            raise ValueError("spring_force_max must be > spring_force_min")
        _non_negative(self, "preload_margin_bar")


@dataclass(frozen=True, slots=True)
class EnvironmentParams:
    """Water depth sets the compensator (ambient) pressure; valves relative to it."""

    depth: float = 2000.0  # m
    seawater_density: float = 1025.0
    atmosphere_bar: float = 1.013
    relief_bar: float = 150.0  # relief valve, above compensator
    cavitation_margin_bar: float = 0.5  # anti-cavitation check valves crack below compensator
    oil_temperature: float = 4.0  # degC

    def __post_init__(self) -> None:
        _non_negative(self, "depth", "cavitation_margin_bar")
        _positive(self, "seawater_density", "relief_bar")

    @property
    def compensator_pressure(self) -> float:
        """Absolute ambient pressure at depth, Pa."""
        return self.atmosphere_bar * BAR + self.seawater_density * 9.80665 * self.depth


@dataclass(frozen=True, slots=True)
class PlantParams:
    motor: MotorParams = field(default_factory=MotorParams)
    pump: PumpParams = field(default_factory=PumpParams)
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    kinematics: KinematicsParams = field(default_factory=KinematicsParams)
    load: LoadParams = field(default_factory=LoadParams)
    failsafe: FailSafeParams = field(default_factory=FailSafeParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)

    def __post_init__(self) -> None:
        fs = self.failsafe
        if fs.spring_area * fs.spring_stroke < self.cylinder.area * self.cylinder.stroke:
            raise ValueError("failsafe.spring_area * spring_stroke must be >= the cylinder's "
                             "swept volume, or ESD cannot close the valve")

    @property
    def spring_full_pressure(self) -> float:
        """Pa abs in the spring cylinder with the spring fully compressed (design data: the
        plant integrates it, the firmware compares its pressure reading with it)."""
        fs = self.failsafe
        return self.environment.compensator_pressure + fs.spring_force_max / fs.spring_area

    @property
    def spring_relaxed_pressure(self) -> float:
        """Pa abs in the spring cylinder at the relaxed end stop."""
        fs = self.failsafe
        return self.environment.compensator_pressure + fs.spring_force_min / fs.spring_area

    @property
    def preloaded_pressure(self) -> float:
        """Pa abs at which preloading stops (full compression plus the preload margin)."""
        return self.spring_full_pressure + self.failsafe.preload_margin_bar * BAR


# --------------------------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SensorParams:
    """An analogue 0-10 V sensor: ``range_lo..range_hi`` maps to 0..10 V, then an ADC."""

    range_lo: float
    range_hi: float
    noise_std: float  # engineering units, white
    adc_bits: int = 12

    def __post_init__(self) -> None:
        if not self.range_hi > self.range_lo:
            raise ValueError("range_hi must be > range_lo")
        _non_negative(self, "noise_std")
        _stated(self, "sensors.*")

    @property
    def quantum(self) -> float:
        return (self.range_hi - self.range_lo) / (2**self.adc_bits - 1)


@dataclass(frozen=True, slots=True)
class SensorSet:
    position: SensorParams = field(
        default_factory=lambda: SensorParams(-30.0, 120.0, 0.03, 14))  # deg
    torque: SensorParams = field(
        default_factory=lambda: SensorParams(-1000.0, 1000.0, 1.5, 14))  # Nm
    pressure: SensorParams = field(
        default_factory=lambda: SensorParams(0.0, 500.0, 0.05, 14))  # bar abs
    motor_speed_noise_rpm: float = 1.0
    motor_current_noise: float = 0.01  # A

    def __post_init__(self) -> None:
        _non_negative(self, "motor_speed_noise_rpm", "motor_current_noise")


# --------------------------------------------------------------------------------------------
# Controller, twin, estimators, detectors
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Position controller with a speed profile and end-of-stroke detection."""

    period: float = 0.01  # s, control loop (100 Hz)
    plant_substeps: int = 2  # plant integration steps per control period
    open_target_deg: float = 90.0
    close_target_deg: float = 0.0
    max_speed_rpm: float = 3000.0
    creep_speed_rpm: float = 900.0  # above the leakage-equivalent speed, or the valve stalls
    slow_zone_deg: float = 6.0  # decelerate linearly inside this distance to the target
    accel_rpm_per_s: float = 20000.0
    eos_tolerance_deg: float = 0.3  # end of stroke when |error| falls below this
    stroke_timeout: float = 60.0  # s
    preload_speed_rpm: float = 3000.0
    preload_timeout: float = 60.0  # s
    esd_timeout: float = 30.0  # s
    init_time: float = 0.5  # s, self-test duration
    closed_tolerance_deg: float = 1.5  # "valve closed" for ESD/initialisation
    stall_dp_bar: float = 100.0  # |p_A - p_B| above this while stroking = stalled
    stall_time: float = 0.2  # s of stall before it ends the stroke
    stall_zone_deg: float = 20.0  # a stall this close to the stop ahead is the end stop
    # With a healthy sensor the valve's position is known: only a stall this close to the stop
    # ahead is the end stop (the wider zone above covers a twin that runs ahead or behind).
    stall_zone_healthy_deg: float = 2.0
    settle_window: float = 0.2  # s: "at rest" = the feedback stayed inside settle_band_deg
    settle_band_deg: float = 0.25  # over the last settle_window (noise-proof, 8 sigma)
    esd_min_time: float = 0.5  # s in S7 before "closed by the spring" may be declared
    # The guard "spring preloaded" accepts a spring-cylinder reading this far below the
    # fully compressed pressure (sensor noise, a little creep while holding).
    preloaded_margin_bar: float = 2.0

    def __post_init__(self) -> None:
        _stated(self, "controller")  # first: its message gives the whole range
        _positive(self, "period", "max_speed_rpm", "creep_speed_rpm", "slow_zone_deg",
                  "accel_rpm_per_s", "eos_tolerance_deg", "stroke_timeout", "preload_speed_rpm",
                  "preload_timeout", "esd_timeout", "closed_tolerance_deg", "stall_dp_bar",
                  "stall_time", "stall_zone_deg", "stall_zone_healthy_deg", "settle_window",
                  "settle_band_deg")
        _non_negative(self, "init_time", "esd_min_time", "preloaded_margin_bar")
        if self.plant_substeps < 1:
            raise ValueError("plant_substeps must be >= 1")
        if self.creep_speed_rpm > self.max_speed_rpm:
            raise ValueError(f"creep_speed_rpm ({self.creep_speed_rpm:g}) must be <= "
                             f"max_speed_rpm ({self.max_speed_rpm:g})")
        if not self.close_target_deg < self.open_target_deg:
            raise ValueError("close_target_deg must be < open_target_deg")
        if self.settle_window < self.period:
            raise ValueError("settle_window must be >= period")

    @property
    def settle_samples(self) -> int:
        """Control periods in the settle window."""
        return max(1, round(self.settle_window / self.period))


@dataclass(frozen=True, slots=True)
class TwinParams:
    """Nominal (design) values the digital twin starts from; estimated ones are updated."""

    eta_open_init: float = 0.72
    eta_close_init: float = 0.72
    coulomb_init: float = 100.0  # Nm
    process_torque_init: float = 0.0  # Nm
    speed_ref_rpm: float = 3000.0  # the efficiencies are referred to this speed
    max_open_loop_strokes: int = 20  # strokes on the twin alone before it is no longer trusted
    # Nm of extra running friction on a seat the twin starts from; None: the design seat factor
    # (plant.load.seat_factor) times coulomb_init. The friction filter estimates it.
    seat_torque_init: float | None = None

    def __post_init__(self) -> None:
        if self.seat_torque_init is not None:
            _non_negative(self, "seat_torque_init")
        if self.max_open_loop_strokes < 1:
            raise ValueError("max_open_loop_strokes must be >= 1")
        _fraction(self, "eta_open_init", "eta_close_init")
        _non_negative(self, "coulomb_init")
        _positive(self, "speed_ref_rpm")


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Kalman-filter parameter estimation (paper eq. 5-13)."""

    window: float = 1.0  # s, observation window tiling each stroke
    min_window: float = 0.3  # s, shorter tail windows are discarded
    eta_var_init: float = 0.01  # (fraction)^2
    eta_q: float = 1.0e-9  # random-walk variance per window
    eta_r_floor: float = 1.0e-6  # lower bound of the observation variance
    # Extra std (efficiency, absolute) of a window that reaches into a seat zone: the leakage
    # there follows the seat friction's pressure, known to the twin only as well as its seat
    # estimate (such windows sat a few tenths of a point low). It keeps them useful to a
    # filter still converging and nearly weightless to one that has.
    eta_seat_window_sigma: float = 0.003
    friction_var_init: float = 2500.0  # Nm^2
    friction_q: float = 0.01  # Nm^2 per window
    friction_r_floor: float = 0.25  # Nm^2
    min_speed_rpm: float = 300.0  # no torque observation below this motor speed
    settle_time: float = 0.5  # s after the start of motion before torque is observed
    steady_min_deg: float = 6.0  # torque is observed only inside this window of the travel,
    steady_max_deg: float = 84.0  # away from the seats (where the twin's friction is plain)
    # ... and, with the twin's seat model, within seat_width_deg of each seat (the creep into
    # the seat at the end of a stroke): the friction filter's seat-friction state.
    observe_seats: bool = True
    # An observation whose innovation exceeds this many standard deviations is rejected: wide,
    # because the tiling of a stroke needs every window, but it stops a wild value.
    innovation_gate: float = 25.0
    # Wear: the efficiency may change by this much (fraction) per stroke of its direction; the
    # random-walk Q per window is max(eta_q, w^2 * window / nominal stroke time)
    # (sva.twin.wear). 1e-4 = 1 point per 100 strokes.
    eta_wear_per_stroke: float = 1.0e-4
    # A step (sudden leak): |y| > eta_step_sigmas * sqrt(S) in eta_step_windows consecutive
    # windows of one sign (false-alarm reasoning in sva.twin.wear).
    eta_step_sigmas: float = 4.0
    eta_step_windows: int = 2
    trend_strokes: int = 20  # stroke-end estimates in the least-squares trends (0x2201)

    def __post_init__(self) -> None:
        _non_negative(self, "eta_wear_per_stroke")
        _positive(self, "eta_step_sigmas")
        if self.eta_step_windows < 1 or self.trend_strokes < 3:
            raise ValueError("eta_step_windows must be >= 1 and trend_strokes >= 3")
        _non_negative(self, "eta_seat_window_sigma")
        _positive(self, "window", "min_window", "eta_var_init", "eta_r_floor",
                  "friction_var_init", "friction_r_floor")
        _non_negative(self, "eta_q", "friction_q", "min_speed_rpm", "settle_time")
        if self.min_window > self.window:
            raise ValueError("min_window must be <= window")
        if not self.steady_min_deg < self.steady_max_deg:
            raise ValueError("steady_min_deg must be < steady_max_deg")
        _positive(self, "innovation_gate")


@dataclass(frozen=True, slots=True)
class DetectorParams:
    """Sensor fault detection and the redundancy manager's switching rules."""

    stuck_window: float = 0.3  # s
    stuck_min_motion_deg: float = 1.0  # twin motion over the window that arms the detector
    # max-min of the position over the stuck window below this = a flat line (stuck). None:
    # designed from false_alarms_per_hour and the sensor's noise (sva.redundancy.residual.
    # flat_line_threshold); a live transmitter always shows its noise.
    stuck_threshold_deg: float | None = None
    stuck_torque_threshold: float = 0.5  # Nm
    range_margin_deg: float = 5.0  # valid position: [stop_min - m, stop_max + m]
    torque_valid_abs: float = 980.0  # |torque| above this is out of range (relief: ~935 Nm)
    range_debounce: int = 3  # consecutive samples
    recovery_time: float = 5.0  # s healthy before switching back to the sensor
    # While the twin moves, a sensor must follow at least this fraction of the twin's motion
    # over the stuck window, or it is stuck (a frozen or stuck-at transmitter).
    stuck_follow_ratio: float = 0.2
    # Residual detection (sva.redundancy.residual): the false-alarm design, per detector and
    # sensor, from which every threshold follows with the sensors' configured noise.
    false_alarms_per_hour: float = 1.0e-4
    cusum_k: float = 1.0  # CUSUM slack, in sigma (best against shifts of about 2 sigma)
    rest_settle_time: float = 0.5  # s after entering a rest state before the valve is still
    rest_reference_time: float = 1.0  # s of readings that make the rest reference
    agreement_window: float = 0.1  # s, mean residual against the twin
    agreement_sigmas: float = 5.0  # P(|N(0,1)| > 5) = 5.7e-7 per stroke
    agreement_vouch_sigmas: float = 3.0  # only agreement this close is evidence of health
    # The residual's slope in steady motion (sva.redundancy.residual.TwinRate), tested with
    # agreement_sigmas over a short window (fast drifts) and a long one (slow drifts).
    rate_window: float = 0.5  # s
    rate_long_window: float = 2.0  # s
    # The twin's rate error in steady motion, as a fraction of the speed, beyond its estimates'
    # variance: the flow model alone (no start timing, no seats: the rate test skips those).
    twin_rate_error: float = 0.0025
    roughness_block: float = 0.2  # s, blocks of the second-difference variance test
    # The twin's model error beyond what its estimate variances say, as a fraction of the
    # travel since it was anchored (leakage that varies with pressure, compression), and of
    # the stem torque it derives from the measured pressures (seal friction, inertia).
    twin_model_error: float = 0.005
    twin_start_error_deg: float = 0.05  # at each start of motion (compression, breakaway)
    twin_torque_error_nm: float = 5.0
    # A sensor is vouched for (and may re-anchor the twin) after this long with every
    # detector OK.
    trust_window: float = 1.0

    def __post_init__(self) -> None:
        _stated(self, "detector")  # first: its message gives the whole range
        if self.stuck_threshold_deg is not None and not self.stuck_threshold_deg > 0.0:
            raise ValueError(f"stuck_threshold_deg must be > 0 (got {self.stuck_threshold_deg!r})")
        _positive(self, "stuck_window", "stuck_min_motion_deg",
                  "stuck_torque_threshold", "torque_valid_abs",
                  "recovery_time")
        _non_negative(self, "range_margin_deg", "twin_model_error", "twin_torque_error_nm",
                      "twin_rate_error",
                      "twin_start_error_deg")
        _fraction(self, "stuck_follow_ratio")
        _positive(self, "false_alarms_per_hour", "cusum_k", "rest_settle_time",
                  "rest_reference_time", "agreement_window", "agreement_sigmas",
                  "agreement_vouch_sigmas", "rate_window", "rate_long_window",
                  "roughness_block", "trust_window")


@dataclass(frozen=True, slots=True)
class ActuatorConfig:
    """Everything that defines one simulated actuator."""

    plant: PlantParams = field(default_factory=PlantParams)
    sensors: SensorSet = field(default_factory=SensorSet)
    controller: ControllerParams = field(default_factory=ControllerParams)
    twin: TwinParams = field(default_factory=TwinParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    detector: DetectorParams = field(default_factory=DetectorParams)
    seed: int = 1
    start_preloaded: bool = True  # start in S4 (closed, spring preloaded) instead of S1 (off)
    autostart: bool = True  # the application starts at power-up; False: SIIS bootloader mode

    def __post_init__(self) -> None:
        # KinematicsParams: the valve's travel lies inside the mechanical stops, or a stroke
        # to a target beyond one never ends (and stalls on the stop)
        kin, ctl = self.plant.kinematics, self.controller
        if not kin.angle_min_deg <= ctl.close_target_deg < ctl.open_target_deg \
                <= kin.angle_max_deg:
            raise ValueError(
                f"controller: the travel {ctl.close_target_deg:g}..{ctl.open_target_deg:g} deg "
                f"must lie inside plant.kinematics' stops {kin.angle_min_deg:g}.."
                f"{kin.angle_max_deg:g} deg")
        tq = self.sensors.torque
        if not self.detector.torque_valid_abs < min(-tq.range_lo, tq.range_hi):
            raise ValueError("detector.torque_valid_abs must be inside the torque sensor's "
                             "range, or a dead (0 V) sensor reads as valid")
