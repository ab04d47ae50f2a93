"""Resistive torque of the process valve: pure functions of angle (and speed).

Sign convention: positive angle/speed = opening.  The stem torque needed to move steadily is
``T = T_run(theta) * sign(omega) + viscous * omega + process_torque``; the process torque is
positive when it pushes the valve towards closed (it must be overcome when opening).

The laws themselves (seat shape, friction ageing) are in :mod:`sva.plant.friction`, shared
with the twin; this module applies them to the plant's true :class:`LoadParams`.
"""

from __future__ import annotations

import math

from sva.config.schema import LoadParams
from sva.plant import friction
from sva.plant.friction import seat_proximity

__all__ = ["breakaway_friction", "running_friction", "seat_proximity", "steady_torque"]


def running_friction(theta: float, load: LoadParams) -> float:
    """Coulomb (running) friction torque magnitude at angle theta, Nm."""
    return friction.load_running_friction(theta, load.coulomb, load.seat_factor,
                                          math.radians(load.seat_width_deg))


def breakaway_friction(theta: float, rest_time: float, load: LoadParams) -> float:
    """Static friction torque magnitude at angle theta after ``rest_time`` s at rest, Nm
    (friction ageing: :func:`sva.plant.friction.breakaway_friction`)."""
    return friction.breakaway_friction(running_friction(theta, load), load.breakaway_ratio,
                                       rest_time, load.dwell_time_constant)


def steady_torque(theta: float, omega: float, load: LoadParams) -> float:
    """Stem torque to keep the valve moving at omega (rad/s), Nm (signed)."""
    sign = 1.0 if omega > 0.0 else -1.0 if omega < 0.0 else 0.0
    return running_friction(theta, load) * sign + load.viscous * omega + load.process_torque
