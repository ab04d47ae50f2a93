"""The simulated actuator hardware: plant state, transmitters, drive signals and faults.

One :meth:`World.exchange` is one control period seen from the hardware: the plant integrates
the drive command over ``plant_substeps`` implicit steps, then every transmitter is sampled.
The order in which noise is drawn (motor speed, position, torque, four pressures, motor
current) is fixed: a seed gives the same run whatever reads the world.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import numpy as np

from sva.config.schema import BAR, RPM, ActuatorConfig
from sva.firmware.io import DriveCommand, Readings
from sva.plant.model import PlantInput, PlantModel, PlantOutputs, PlantState, step
from sva.profile import FaultKind, SensorId
from sva.world.sensors import AnalogueSensor, Fault, NoiseSource

log = logging.getLogger(__name__)


class Truth(NamedTuple):
    """What only the simulation knows, at the time of the last sample."""

    t: float
    position: float  # deg, the valve's true angle
    torque: float  # N m, the true stem torque
    x: float  # m, piston position
    displaced: float  # m^3, pump displacement integral (|D * omega| dt)
    leaked: float  # m^3, oil leaked inside the pump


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
        self.pressure_sensors = [AnalogueSensor(sc.pressure, self._noise) for _ in range(4)]
        self.plant: PlantState = self.model.initial_state(0.0, preloaded=cfg.start_preloaded)
        self._outputs: PlantOutputs = self.model.outputs(self.plant)

    @property
    def t(self) -> float:
        return self.plant.t

    # ---- ActuatorIO ----------------------------------------------------------------------
    def read(self) -> Readings:
        # No period has passed: the drive's speed measurement (a count over a period) is 0.
        return self._sample(0.0)

    def exchange(self, drive: DriveCommand, dt: float) -> Readings:
        u = PlantInput._make(drive)
        m = self.model
        s = self.plant
        h = dt / self.n_sub
        omega_sum = 0.0
        for _ in range(self.n_sub):
            s = step(s, u, m, h)
            omega_sum += s.omega
        self.plant = s
        noise_rpm = self.config.sensors.motor_speed_noise_rpm
        omega_meas = omega_sum / self.n_sub + noise_rpm * RPM * self._noise.normal()
        return self._sample(omega_meas)

    def _sample(self, omega_meas: float) -> Readings:
        s = self.plant
        t = s.t
        out = self.model.outputs(s)
        self._outputs = out
        pos = self.sensors[SensorId.POSITION].read(math.degrees(out.angle), t)
        tq = self.sensors[SensorId.TORQUE].read(out.stem_torque, t)
        ps = self.pressure_sensors
        return Readings(
            t=t, position=pos, torque=tq,
            p_a=ps[0].read(out.p_a / BAR, t), p_b=ps[1].read(out.p_b / BAR, t),
            p_spring=ps[2].read(out.p_s / BAR, t), p_comp=ps[3].read(out.p_comp / BAR, t),
            motor_speed=omega_meas,
            motor_current=s.current
            + self.config.sensors.motor_current_noise * self._noise.normal(),
            oil_temperature=self.config.plant.environment.oil_temperature)

    # ---- truth -----------------------------------------------------------------------------
    def truth(self) -> Truth:
        s, out = self.plant, self._outputs
        return Truth(t=s.t, position=math.degrees(out.angle), torque=out.stem_torque, x=s.x,
                     displaced=s.displaced, leaked=s.leaked)

    # ---- FaultInjector -------------------------------------------------------------------
    def inject_fault(self, sensor: SensorId | str, kind: FaultKind | int,
                     value: float = 0.0) -> None:
        sid = SensorId.parse(sensor)
        fault = Fault(FaultKind(kind), value, self.t)
        self.sensors[sid].inject(fault)
        log.info("t=%.2f fault injected on %s: %s %.3g", self.t, sid.key, fault.kind.name,
                 value)

    def clear_fault(self, sensor: SensorId | str) -> None:
        sid = SensorId.parse(sensor)
        self.sensors[sid].clear()
        log.info("t=%.2f fault cleared on %s", self.t, sid.key)

    def fault_injected(self, sensor: SensorId | str) -> bool:
        return self.sensors[SensorId.parse(sensor)].fault is not None
