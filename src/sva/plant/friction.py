"""The valve's friction laws as pure functions of numbers: one copy for the plant and the twin.

The plant (:mod:`sva.plant.load`) evaluates them with its true load parameters; the twin
(:mod:`sva.twin.model`) with the design data of the configuration and its estimated friction.
They share the *law* (the shape a datasheet gives), never values: that is why the firmware
packages may import this module and :mod:`sva.plant.kinematics`, but nothing else of the plant
(``tests/test_layering.py``).  No configuration types here, so neither side depends on how the
other stores its numbers.

Sign convention: positive angle = opening; 0 rad = closed seat, pi/2 rad = open seat.
"""

from __future__ import annotations

import math
from typing import Final

# (Final: a compiled build keeps them in C statics, not in the module's dict.)
SEAT_CLOSED: Final = 0.0  # rad
SEAT_OPEN: Final = math.pi / 2.0  # rad


def seat_proximity(theta: float, width: float) -> float:
    """1 at a seat, falling linearly to 0 at ``width`` rad from it (the seat-shape term)."""
    d = min(abs(theta - SEAT_CLOSED), abs(theta - SEAT_OPEN))
    return max(0.0, 1.0 - d / width)


def running_friction(coulomb: float, seat_torque: float, proximity: float) -> float:
    """Running (Coulomb) friction magnitude, Nm: ``coulomb`` away from the seats plus
    ``seat_torque`` (Nm) times the seat proximity (0..1)."""
    return coulomb + seat_torque * proximity


def load_running_friction(theta: float, coulomb: float, seat_factor: float,
                          seat_width: float) -> float:
    """Running friction magnitude of a valve load at ``theta``, Nm: ``coulomb`` away from the
    seats, plus ``seat_factor * coulomb`` times the seat proximity within ``seat_width`` rad of
    a seat (the plant's law; :mod:`sva.plant.load` and the plant model both evaluate it)."""
    if seat_factor == 0.0:  # no seat term: no proximity to compute
        return coulomb
    return running_friction(coulomb, coulomb * seat_factor, seat_proximity(theta, seat_width))


def breakaway_friction(running: float, breakaway_ratio: float, rest_time: float,
                       dwell_time_constant: float) -> float:
    """Static friction magnitude after ``rest_time`` s at rest, Nm.

    Static friction grows with the time the contact has been at rest (friction ageing), so the
    full ``breakaway_ratio * running`` is met when a stroke starts from a dwell, while the
    micro-stops of a hydraulic oscillation during a stroke only see the running friction.
    Without this, a step change from running to breakaway friction sustains a stick-slip limit
    cycle at the hydraulic natural frequency.
    """
    ageing = 1.0 - math.exp(-rest_time / dwell_time_constant)
    return (1.0 + (breakaway_ratio - 1.0) * ageing) * running
