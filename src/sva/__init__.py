"""Virtual subsea valve actuator with an embedded digital twin (SIIS Level 2 CANopen)."""

__version__ = "0.1.0"
