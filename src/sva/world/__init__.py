"""The simulated world the actuator's firmware acts on: plant, sensors with their noise and
injected faults, and the ground truth only a simulation knows.

:class:`World` implements :class:`sva.firmware.io.ActuatorIO`; it outlives a reset of the
firmware (NMT reset node restarts the controller, not the valve).
"""

from sva.world.world import MUTABLE_SECTIONS, SENSORS, Truth, World, sensor_key

__all__ = ["MUTABLE_SECTIONS", "SENSORS", "Truth", "World", "sensor_key"]
