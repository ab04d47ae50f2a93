"""The actuator controller's I/O boundary: what the firmware reads and what it drives.

Everything the firmware knows about the world arrives as :class:`Readings` once per control
period; everything it does to the world leaves as a :class:`DriveCommand`. Behind
:class:`ActuatorIO` sits either the simulated world (:class:`sva.world.World`) or, on a HIL
rig, real sensors and a real drive. The firmware never sees anything else: not the plant's
state, not the truth, not which fault was injected.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

from sva.profile import FaultKind, SensorId


class Readings(NamedTuple):
    """One sample of every input, taken at the end of a control period."""

    t: float  # s, sample time on the I/O's clock (monotonic; it does not restart on reset)
    position: float  # deg, position transmitter after the ADC
    torque: float  # N m, stem torque transmitter
    p_a: float  # bar abs, chamber A
    p_b: float  # bar abs, chamber B
    p_spring: float  # bar abs, spring cylinder
    p_comp: float  # bar abs, compensator
    motor_speed: float  # rad/s, the drive's speed averaged over the period (encoder count)
    motor_current: float  # A
    oil_temperature: float  # degC


class DriveCommand(NamedTuple):
    """The outputs: the motor drive's speed set-point and the valve block's solenoids."""

    omega_cmd: float = 0.0  # rad/s, motor speed set-point
    blocking_open: bool = False  # pump ports connected to the cylinder
    solenoid_energised: bool = True  # fail-safe spring held (de-energised = ESD)
    preload: bool = False  # pump ports switched to compensator -> spring cylinder
    powered: bool = True


@runtime_checkable
class ActuatorIO(Protocol):
    """The actuator's hardware as the firmware's host sees it."""

    def read(self) -> Readings:
        """Sample every input now (at power-on or after a reset)."""
        ...

    def exchange(self, drive: DriveCommand, dt: float) -> Readings:
        """Apply ``drive`` for the next ``dt`` seconds; return the readings at its end."""
        ...


@runtime_checkable
class FaultInjector(Protocol):
    """Test-mode capability of an I/O that can falsify its own sensors (the simulated world
    can; a HIL rig may not). The node offers it through 0x2101 only in test mode."""

    def inject_fault(self, sensor: SensorId, kind: FaultKind, value: float = 0.0) -> None: ...

    def clear_fault(self, sensor: SensorId) -> None: ...

    def fault_injected(self, sensor: SensorId) -> bool: ...
