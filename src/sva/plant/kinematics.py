"""Linear (piston) to rotary (valve stem) kinematics: pure functions of position.

Valve angle convention: 0 deg = closed, 90 deg = open; the cylinder's mechanical stops are at
``angle_min_deg``/``angle_max_deg``.  ``arm`` is dx/dtheta (m/rad): the torque arm, constant for a
rack-and-pinion, growing towards the ends of travel for a scotch-yoke.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sva.config.schema import CylinderParams, KinematicsParams


@dataclass(frozen=True, slots=True)
class Kinematics:
    kind: str
    theta_min: float  # rad, at x = 0
    theta_max: float  # rad, at x = stroke
    stroke: float  # m
    radius: float  # rack-and-pinion pitch radius, m
    yoke: float  # scotch-yoke offset L, m
    theta_mid: float

    @classmethod
    def from_params(cls, kin: KinematicsParams, cyl: CylinderParams) -> Kinematics:
        tmin = math.radians(kin.angle_min_deg)
        tmax = math.radians(kin.angle_max_deg)
        mid = 0.5 * (tmin + tmax)
        radius = cyl.stroke / (tmax - tmin)
        yoke = 0.5 * cyl.stroke / math.tan(0.5 * (tmax - tmin))
        return cls(kin.kind, tmin, tmax, cyl.stroke, radius, yoke, mid)

    def angle(self, x: float) -> float:
        """Valve angle (rad) at piston position x (m)."""
        if self.kind == "rack_pinion":
            return self.theta_min + x / self.radius
        return self.theta_mid + math.atan((x - 0.5 * self.stroke) / self.yoke)

    def position(self, theta: float) -> float:
        """Piston position (m) at valve angle theta (rad)."""
        if self.kind == "rack_pinion":
            return (theta - self.theta_min) * self.radius
        return 0.5 * self.stroke + self.yoke * math.tan(theta - self.theta_mid)

    def arm(self, x: float) -> float:
        """dx/dtheta (m/rad) at piston position x: torque = force * arm."""
        if self.kind == "rack_pinion":
            return self.radius
        u = (x - 0.5 * self.stroke) / self.yoke
        return self.yoke * (1.0 + u * u)
