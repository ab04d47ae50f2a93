"""Resistive torque of the process valve: pure functions of angle (and speed).

Sign convention: positive angle/speed = opening.  The stem torque needed to move steadily is
``T = T_run(theta) * sign(omega) + viscous * omega + process_torque``; the process torque is
positive when it pushes the valve towards closed (it must be overcome when opening).
"""

from __future__ import annotations

import math

from sva.config.schema import LoadParams

SEAT_CLOSED = 0.0  # rad
SEAT_OPEN = math.pi / 2.0  # rad


def seat_proximity(theta: float, width: float) -> float:
    """1 at a seat, falling linearly to 0 at ``width`` rad from it."""
    d = min(abs(theta - SEAT_CLOSED), abs(theta - SEAT_OPEN))
    return max(0.0, 1.0 - d / width)


def running_friction(theta: float, load: LoadParams) -> float:
    """Coulomb (running) friction torque magnitude at angle theta, Nm."""
    if load.seat_factor == 0.0:
        return load.coulomb
    return load.coulomb * (1.0 + load.seat_factor *
                           seat_proximity(theta, math.radians(load.seat_width_deg)))


def breakaway_friction(theta: float, rest_time: float, load: LoadParams) -> float:
    """Static friction torque magnitude at angle theta after ``rest_time`` s at rest, Nm.

    Static friction grows with the time the contact has been at rest (friction ageing), so the
    full breakaway torque is met when a stroke starts from a dwell, while the micro-stops of a
    hydraulic oscillation during a stroke only see the running friction.  Without this, a
    step change from running to breakaway friction sustains a stick-slip limit cycle at the
    hydraulic natural frequency.
    """
    ageing = 1.0 - math.exp(-rest_time / load.dwell_time_constant)
    return (1.0 + (load.breakaway_ratio - 1.0) * ageing) * running_friction(theta, load)


def steady_torque(theta: float, omega: float, load: LoadParams) -> float:
    """Stem torque to keep the valve moving at omega (rad/s), Nm (signed)."""
    sign = 1.0 if omega > 0.0 else -1.0 if omega < 0.0 else 0.0
    return running_friction(theta, load) * sign + load.viscous * omega + load.process_torque
