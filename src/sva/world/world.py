"""The simulated actuator hardware: plant state, transmitters, drive signals and faults.

One :meth:`World.exchange` is one control period seen from the hardware: the plant integrates
the drive command over ``plant_substeps`` implicit steps, then every transmitter is sampled.
The order in which noise is drawn (motor speed, position, torque, four pressures, motor
current) is fixed: a seed gives the same run whatever reads the world.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import NamedTuple

import numpy as np

from sva.config.schema import BAR, RAD_TO_DEG, RPM, ActuatorConfig, PlantParams
from sva.firmware.io import DriveCommand, Readings
from sva.plant.model import PlantInput, PlantModel, PlantOutputs, PlantState, step
from sva.profile import FaultKind, SensorId
from sva.world.sensors import AnalogueSensor, Fault, FaultState, NoiseSource, SpeedSensor

log = logging.getLogger(__name__)

#: The parts of :class:`PlantParams` a running world may change (see :meth:`World.set_plant`).
MUTABLE_SECTIONS = ("pump", "motor", "load")


#: Every measurement the world produces that a fault can be injected on. The bus can select only
#: the two redundant ones (:class:`sva.profile.SensorId`); a simulation reaches them all.
SENSORS = ("position", "torque", "p_a", "p_b", "p_spring", "p_comp", "motor_speed")


def sensor_key(sensor: SensorId | str) -> str:
    """The world's name of a sensor: a :class:`SensorId`, its key, or one of :data:`SENSORS`."""
    if isinstance(sensor, SensorId):
        return sensor.key
    if isinstance(sensor, str) and sensor.strip().lower() in SENSORS:
        return sensor.strip().lower()
    try:
        return SensorId.parse(sensor).key
    except ValueError:
        raise ValueError(f"unknown sensor {sensor!r} (one of {', '.join(SENSORS)})") from None


class Truth(NamedTuple):
    """What only the simulation knows, at the time of the last sample."""

    t: float
    position: float  # deg, the valve's true angle
    torque: float  # N m, the true stem torque
    x: float  # m, piston position
    displaced: float  # m^3, pump displacement integral (|D * omega| dt)
    leaked: float  # m^3, oil leaked inside the pump


def _readings(fields: tuple[float, float, float, float, float, float, float, float, float,
                             float]) -> Readings:
    """A Readings from its fields in order: the tuple's own constructor, not the NamedTuple's
    (a Python function: an interpreted call every period, even from compiled code)."""
    return tuple.__new__(Readings, fields)


class World:
    """Plant + sensors + faults for one actuator, seeded by ``config.seed``."""

    def __init__(self, config: ActuatorConfig | None = None) -> None:
        cfg = config or ActuatorConfig()
        self.config = cfg
        self.model = PlantModel(cfg.plant)
        self.n_sub = cfg.controller.plant_substeps
        self._noise = NoiseSource(np.random.default_rng(cfg.seed))
        sc = cfg.sensors
        self.sensors = {
            SensorId.POSITION: AnalogueSensor(sc.position, self._noise),
            SensorId.TORQUE: AnalogueSensor(sc.torque, self._noise),
        }
        self._position_sensor = self.sensors[SensorId.POSITION]
        self._torque_sensor = self.sensors[SensorId.TORQUE]
        self.pressure_sensors = [AnalogueSensor(sc.pressure, self._noise) for _ in range(4)]
        self.speed_sensor = SpeedSensor(sc.motor_speed_noise_rpm * RPM, self._noise)
        ps = self.pressure_sensors
        self.channels: dict[str, FaultState] = {
            "position": self.sensors[SensorId.POSITION], "torque": self.sensors[SensorId.TORQUE],
            "p_a": ps[0], "p_b": ps[1], "p_spring": ps[2], "p_comp": ps[3],
            "motor_speed": self.speed_sensor}
        self.plant: PlantState = self.model.initial_state(0.0, preloaded=cfg.start_preloaded)
        self._outputs: PlantOutputs = self.model.outputs(self.plant)
        # Read every period: the configuration's values as plain attributes.
        self._current_noise = sc.motor_current_noise
        self._oil_temperature = cfg.plant.environment.oil_temperature
        # The drive as the plant's input, kept while the firmware sends the same command
        # object (at rest it sends one constant hold command for seconds on end).
        self._drive: DriveCommand | None = None
        self._input = PlantInput()

    @property
    def t(self) -> float:
        return self.plant.t

    # ---- ActuatorIO ----------------------------------------------------------------------
    def read(self) -> Readings:
        # No period has passed: the drive's speed measurement (a count over a period) is 0.
        return self._sample(0.0)

    def exchange(self, drive: DriveCommand, dt: float) -> Readings:
        if drive is not self._drive:
            # (the same five fields in the same order: the tuple's own constructor, not
            # _make, a Python function)
            self._drive, self._input = drive, tuple.__new__(PlantInput, drive)
        u = self._input
        m = self.model
        s = self.plant
        n_sub = self.n_sub
        h = dt / n_sub
        omega_sum = 0.0
        for _ in range(n_sub):
            s = step(s, u, m, h)
            omega_sum += s.omega
        self.plant = s
        return self._sample(self.speed_sensor.read(omega_sum / n_sub, s.t))

    def _sample(self, omega_meas: float) -> Readings:
        s = self.plant
        t = s.t
        out = self.model.outputs(s)
        self._outputs = out
        pos_s, tq_s = self._position_sensor, self._torque_sensor
        pa, pb, ps, pc = self.pressure_sensors
        current_noise = self._current_noise
        if pos_s.fault is None and tq_s.fault is None and pa.fault is None \
                and pb.fault is None and ps.fault is None and pc.fault is None:
            # No fault anywhere (the common case): the seven draws at once, in the order
            # the sensors are read one by one below.
            z = self._noise.normals(7)
            return _readings((
                t, pos_s.adc(out.angle * RAD_TO_DEG + pos_s.noise_std * z[0]),
                tq_s.adc(out.stem_torque + tq_s.noise_std * z[1]),
                pa.adc(out.p_a / BAR + pa.noise_std * z[2]),
                pb.adc(out.p_b / BAR + pb.noise_std * z[3]),
                ps.adc(out.p_s / BAR + ps.noise_std * z[4]),
                pc.adc(out.p_comp / BAR + pc.noise_std * z[5]), omega_meas,
                s.current + current_noise * z[6], self._oil_temperature))
        pos = pos_s.read(out.angle * RAD_TO_DEG, t)
        tq = tq_s.read(out.stem_torque, t)
        # The field order of Readings. The arguments are evaluated left to right: the noise is
        # drawn in the documented order.
        return _readings((
            t, pos, tq, pa.read(out.p_a / BAR, t), pb.read(out.p_b / BAR, t),
            ps.read(out.p_s / BAR, t), pc.read(out.p_comp / BAR, t), omega_meas,
            s.current + current_noise * self._noise.normal(), self._oil_temperature))

    # ---- the plant changing under the firmware (wear, leaks, a jam: simulation only) -------
    def set_plant(self, params: PlantParams) -> None:
        """Go on with the plant described by ``params``, from the state it is in now.

        The state is physical (piston position and speed, oil volumes, motor speed), so it
        keeps its meaning when the pump, the motor or the valve's load change. Parameters
        that define what the state means (the cylinder's and the spring's geometry, the
        compensator pressure) would make pressures jump: :data:`MUTABLE_SECTIONS` is what a
        scenario may change.
        """
        self.model = PlantModel(params)
        self.config = dataclasses.replace(self.config, plant=params)
        self._oil_temperature = params.environment.oil_temperature
        self._outputs = self.model.outputs(self.plant)

    # ---- truth -----------------------------------------------------------------------------
    @property
    def outputs(self) -> PlantOutputs:
        """The plant's outputs at the last sample (what the transmitters measured)."""
        return self._outputs

    @property
    def position(self) -> float:
        """deg, the valve's true angle at the last sample (:attr:`Truth.position`)."""
        return self._outputs.angle * RAD_TO_DEG

    def truth(self) -> Truth:
        s, out = self.plant, self._outputs
        # (t, position, torque, x, displaced, leaked): the tuple's own constructor, every
        # period a simulation samples (the NamedTuple's is a Python function)
        return tuple.__new__(Truth, (s.t, out.angle * RAD_TO_DEG, out.stem_torque, s.x,
                                     s.displaced, s.leaked))

    # ---- FaultInjector -------------------------------------------------------------------
    def inject_fault(self, sensor: SensorId | str, kind: FaultKind | int,
                     value: float = 0.0) -> None:
        """Fault ``sensor`` (a :class:`SensorId` or any of :data:`SENSORS`; values in the
        reading's unit: deg, N m, bar, rpm for the motor speed)."""
        key = sensor_key(sensor)
        fault = Fault(FaultKind(kind), value, self.t)
        self.channels[key].inject(fault)
        log.info("t=%.2f fault injected on %s: %s %.3g", self.t, key, fault.kind.name, value)

    def clear_fault(self, sensor: SensorId | str) -> None:
        key = sensor_key(sensor)
        self.channels[key].clear()
        log.info("t=%.2f fault cleared on %s", self.t, key)

    def fault_injected(self, sensor: SensorId | str) -> bool:
        return self.channels[sensor_key(sensor)].fault is not None
