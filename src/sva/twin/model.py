"""The digital twin: a modular state-space model of motor, pump, cylinder, load and spring.

Each module has the form of the paper's eq. 3-4 (Shumway & Stoffer with inputs)::

    x_k = Phi x_{k-1} + Upsilon u_k          (state update)
    y_k = H x_{k-1}  + Gamma u_k             (output)

with scalar blocks, written out rather than as matrices because they are 1x1 or 1x2 and run
100 times a second:

* motor: output = the drive's measured speed (always available); no state;
* pump: y = Gamma(eta) u, u = [omega], the delivered flow with a laminar leakage
  ``Q = D*omega - sign(omega) * D*omega_ref*(1 - eta) * dp / dp_run``: ``eta`` is the
  volumetric efficiency at the reference speed in steady running at mid-travel, estimated
  separately for opening and closing; ``dp / dp_run`` is the twin's pressure difference over
  the one that running load needs (:meth:`DigitalTwin.leak_ratio`), so the leakage grows on a
  seat and helps a start from a pressure held the other way, as in the plant. The leakage
  flow does not scale with speed, which is why the efficiency "rises with speed";
* cylinder: states p_A, p_B (gauge, relative to the compensator) and x.  While p_A - p_B is
  short of what the load needs to move (the load module's torque / (A * arm)), the pump's flow
  compresses the delivery chamber and decompresses the suction chamber,
  p_k = p_{k-1} +- (dt * beta / V) Q_k, the suction side being held at the anti-cavitation valves'
  cracking pressure; once it is reached, x_k = x_{k-1} + (dt/A) Q_k, clamped at the end stops.
  A blocked cylinder keeps its trapped pressures.  The kinematics give the valve angle;
* load: y = H theta_p + viscous*omega_v with H = [sign(omega_v), 1, sign(omega_v)*s(theta)] and
  the parameter vector theta_p = [Coulomb friction, process torque, seat friction] (estimated);
  s(theta) is the seat-shape term (1 on a seat, 0 at ``seat_width_deg`` from it).  To start
  moving, the stem must also overcome the static friction, which grows with the time at rest
  up to ``breakaway_ratio`` times the running friction (friction ageing); the laws and the
  seat width, breakaway ratio and ageing time constant are the design data
  (:mod:`sva.plant.friction`), the friction levels are estimated;
* fail-safe spring: quasi-static, the spring pushes oil through the damping orifice on ESD.

It is simpler than the plant: no inertia, no pressure dynamics beyond the oil's compliance,
no stick-slip.  It shares the design data (geometry, displacement, spring, the friction laws
and their shape parameters) with the plant configuration, but never the plant's state or its
true efficiency and friction levels.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sva.config.schema import BAR, RPM, PlantParams, TwinParams
from sva.firmware.io import DriveCommand
from sva.plant.friction import breakaway_friction, running_friction, seat_proximity
from sva.plant.kinematics import Kinematics


class TwinOutputs(NamedTuple):
    angle: float  # rad
    speed: float  # rad/s (valve)
    torque: float  # Nm, stem torque
    dp: float  # Pa, A - B (quasi-static)
    flow: float  # m^3/s into chamber A


class DigitalTwin:
    """Open-loop physics model fed with the controller's commands and the drive's signals."""

    def __init__(self, plant: PlantParams, twin: TwinParams) -> None:
        self.kin = Kinematics.from_params(plant.kinematics, plant.cylinder)
        self.area = plant.cylinder.area
        self.stroke = plant.cylinder.stroke
        self.arm_ref = self.kin.arm(0.5 * self.stroke)  # the efficiencies' reference: mid-travel
        self.disp = plant.pump.displacement
        self.omega_ref = twin.speed_ref_rpm * RPM
        load = plant.load  # design values: the friction laws' shape, not their levels
        self.viscous = load.viscous
        self.seat_width = math.radians(load.seat_width_deg)
        self.breakaway_ratio = load.breakaway_ratio
        self.dwell_time_constant = load.dwell_time_constant
        fs = plant.failsafe
        self.spring_area = fs.spring_area
        self.spring_stroke = fs.spring_stroke
        self.f_min = fs.spring_force_min
        self.k_spring = (fs.spring_force_max - fs.spring_force_min) / fs.spring_stroke
        self.orifice_k = fs.orifice_cd * fs.orifice_area * math.sqrt(2.0 / fs.oil_density)
        self.orifice_tr = fs.orifice_transition_bar * BAR
        self.g_vent = fs.vent_conductance
        self.beta = plant.cylinder.bulk_modulus
        self.v0 = plant.cylinder.dead_volume
        self.floor = -plant.environment.cavitation_margin_bar * BAR
        # Parameters (written by the estimators).
        self.eta_open = twin.eta_open_init
        self.eta_close = twin.eta_close_init
        self.coulomb = twin.coulomb_init
        self.process_torque = twin.process_torque_init
        # Extra friction on a seat (Nm): the datasheet's seat factor applied to the twin's own
        # friction belief, unless configured.
        self.seat_torque = (load.seat_factor * twin.coulomb_init if twin.seat_torque_init is None
                            else twin.seat_torque_init)
        # State.
        self.x = 0.0
        self.p_a = 0.0  # Pa gauge
        self.p_b = 0.0
        self.spring = fs.spring_stroke
        self.absorbed = 0.0  # m^3 of pump flow that went into compressing oil (cumulative)
        # s, the integral of the leak ratio while pumping (cumulative): the time the pump
        # leaked as much as in steady running; what an efficiency window is measured over.
        self.leak_time = 0.0
        self.path_deg = 0.0  # cumulative modelled motion (deg), not moved by anchoring
        self.speed = 0.0
        self.flow = 0.0
        self.rest = 1.0e3  # s the piston has been at rest (friction ageing); boot: long at rest
        self.anchored = False

    # ---- modules -------------------------------------------------------------------------
    def leak_ratio(self, omega: float) -> float:
        """The pump's leakage now relative to its leakage in steady running at this angle.

        The leakage is a laminar flow through the pump's clearances, driven by the pressure
        difference across it (the plant's ``g * (p_A - p_B)``); ``eta`` is the efficiency in
        steady running at mid-travel, where that difference is what the load away from the
        seats needs (``arm_ref``: the torque arm there).
        Elsewhere it scales with the twin's own pressure difference: more on a seat (the seat
        friction's pressure), less while the oil is still being compressed at a start, and
        negative (the leak helps) while the delivery side is still the low one, as when a
        close starts from the pressure that held the valve open."""
        sign = 1.0 if omega > 0.0 else -1.0
        run = sign * (self.coulomb * sign + self.process_torque) / (self.area * self.arm_ref)
        if run <= 0.0:  # the process torque drives this way: no running pressure to scale by
            return 1.0
        return sign * (self.p_a - self.p_b) / run

    def pump_flow(self, omega: float, ratio: float = 1.0) -> float:
        """Pump module: delivered flow for motor speed ``omega`` (rad/s), with the leakage
        at ``ratio`` times its steady-running level (:meth:`leak_ratio`)."""
        if omega == 0.0:
            return 0.0
        eta = self.eta_open if omega > 0.0 else self.eta_close
        leak = self.disp * self.omega_ref * (1.0 - eta) * ratio
        mag = self.disp * abs(omega) - leak
        if mag <= 0.0:
            return 0.0
        return mag if omega > 0.0 else -mag

    def seat_proximity(self, theta: float | None = None) -> float:
        """The seat-shape term s(theta) at ``theta`` (rad; default: the twin's angle), 0..1."""
        return seat_proximity(self.angle if theta is None else theta, self.seat_width)

    def running_friction(self, theta: float) -> float:
        """Running friction magnitude (Nm) at ``theta`` (rad): Coulomb plus the seat term."""
        return running_friction(self.coulomb, self.seat_torque, self.seat_proximity(theta))

    def load_torque(self, speed: float, theta: float | None = None) -> float:
        """Load module: stem torque at valve speed ``speed`` (rad/s) and angle ``theta`` (rad;
        default: the twin's angle)."""
        sign = 1.0 if speed > 0.0 else -1.0 if speed < 0.0 else 0.0
        th = self.angle if theta is None else theta
        return self.running_friction(th) * sign + self.process_torque + self.viscous * speed

    def start_torque(self, sign: float, theta: float) -> float:
        """Stem torque (Nm, signed) to start or keep moving in direction ``sign`` at ``theta``:
        the static friction after the twin's time at rest (0 while it moves)."""
        friction = breakaway_friction(self.running_friction(theta), self.breakaway_ratio,
                                      self.rest, self.dwell_time_constant)
        return friction * sign + self.process_torque + self.viscous * sign * 1e-3

    def spring_flow(self) -> float:
        """Fail-safe module: flow from the released spring through the orifice into B."""
        if self.spring <= 0.0:
            return 0.0
        arm = self.kin.arm(self.x)
        p_spring = (self.f_min + self.k_spring * self.spring) / self.spring_area
        # Chamber B must carry the closing load; A vents through the ESD valve.
        closing = max(self.running_friction(self.angle) - self.process_torque, 0.0) / (
            self.area * arm)
        q = 0.0
        for _ in range(3):  # fixed point on the vent back-pressure
            p_b = closing + q / self.g_vent
            dp = p_spring - p_b
            if dp <= 0.0:
                return 0.0
            q = self.orifice_k * dp / math.sqrt(dp + self.orifice_tr)
        return q

    # ---- step ------------------------------------------------------------------------------
    def step(self, u: DriveCommand, omega_meas: float, dt: float) -> None:
        """Advance by dt with the controller's valve commands and the measured motor speed."""
        x = self.x
        arm = self.kin.arm(x)
        released = not u.solenoid_energised or not u.powered
        flow = 0.0
        if u.blocking_open and not u.preload:
            ratio = self.leak_ratio(omega_meas) if omega_meas != 0.0 else 0.0
            flow = self.pump_flow(omega_meas, ratio)
            self.leak_time += dt * ratio
        elif u.preload and not released:
            q = self.pump_flow(abs(omega_meas))
            self.spring = min(self.spring_stroke, self.spring + dt * q / self.spring_area)
        moved = 0.0  # oil volume that moves the piston
        if released:
            q = self.spring_flow()
            q = min(q, x * self.area / dt) if dt > 0.0 else q  # B can't take more than the stroke
            self.spring = max(0.0, self.spring - dt * q / self.spring_area)
            flow -= q
            moved = dt * flow
            self.p_a = 0.0
            self.p_b = max(self.running_friction(self.angle) - self.process_torque, 0.0) / (
                self.area * arm)
        elif flow != 0.0:
            moved = self._pressurise(dt * flow, x, arm)
            self.absorbed += abs(dt * flow) - abs(moved)
        x_new = min(max(x + moved / self.area, 0.0), self.stroke)
        self.speed = (x_new - x) / dt / arm if dt > 0.0 else 0.0
        self.rest = self.rest + dt if x_new == x else 0.0
        if x_new != x:
            self.path_deg += math.degrees(self.kin.angle(x_new) - self.kin.angle(x))
        self.flow = flow
        self.x = x_new

    def _pressurise(self, vol: float, x: float, arm: float) -> float:
        """Put ``vol`` (m^3, + into A) into the chambers; return the part that moves the piston."""
        beta = self.beta
        va = self.v0 + self.area * x
        vb = self.v0 + self.area * (self.stroke - x)
        if vol > 0.0:
            hi, lo, v_hi, v_lo, sign = self.p_a, self.p_b, va, vb, 1.0
        else:
            hi, lo, v_hi, v_lo, sign = self.p_b, self.p_a, vb, va, -1.0
        v = abs(vol)
        theta = self.kin.angle(x)
        need = sign * self.start_torque(sign, theta) / (self.area * arm)  # dp magnitude to move
        if hi - lo > need:
            # Less friction ahead than the oil holds (broken away, leaving a seat): the
            # compressed oil expands into motion, as it does in the plant.
            hi, lo, released = self._release(hi, lo, need, v_hi, v_lo)
            if sign > 0.0:
                self.p_a, self.p_b = hi, lo
            else:
                self.p_b, self.p_a = hi, lo
            return sign * (v + released)
        left = 0.0
        k_a = beta * (1.0 / v_hi + 1.0 / v_lo)  # both chambers change
        v_floor = max(lo - self.floor, 0.0) * v_lo / beta  # until suction reaches the floor
        v_need = (need - (hi - lo)) / k_a
        if v_need <= min(v, v_floor):
            v_need = max(v_need, 0.0)
            hi += v_need * beta / v_hi
            lo -= v_need * beta / v_lo
            left = v - v_need
        elif v <= v_floor:
            hi += v * beta / v_hi
            lo -= v * beta / v_lo
        else:
            hi += v_floor * beta / v_hi
            lo = min(lo, self.floor) if v_floor == 0.0 else self.floor
            v -= v_floor
            v_need = (need - (hi - lo)) * v_hi / beta
            if v_need <= v:
                hi = max(hi, lo + need)
                left = v - max(v_need, 0.0)
            else:
                hi += v * beta / v_hi
        if sign > 0.0:
            self.p_a, self.p_b = hi, lo
        else:
            self.p_b, self.p_a = hi, lo
        return sign * left

    def _release(self, hi: float, lo: float, need: float, v_hi: float, v_lo: float
                 ) -> tuple[float, float, float]:
        """Expand the oil down to the pressure difference ``need``: (hi, lo, volume, m^3)."""
        beta = self.beta
        excess = (hi - lo) - need
        if lo <= self.floor:  # suction held by the anti-cavitation valves: delivery expands
            return hi - excess, lo, excess * v_hi / beta
        vol = excess / (beta * (1.0 / v_hi + 1.0 / v_lo))
        return hi - vol * beta / v_hi, lo + vol * beta / v_lo, vol

    @property
    def dp(self) -> float:
        return self.p_a - self.p_b

    # ---- outputs and anchoring ---------------------------------------------------------------
    @property
    def angle(self) -> float:
        return self.kin.angle(self.x)

    @property
    def angle_deg(self) -> float:
        return math.degrees(self.kin.angle(self.x))

    def outputs(self) -> TwinOutputs:
        x, kin, speed, area = self.x, self.kin, self.speed, self.area
        arm = kin.arm(x)
        # at rest the stem carries the trapped pressure (dp * area * arm)
        torque = self.load_torque(speed) if speed != 0.0 else (self.p_a - self.p_b) * area * arm
        return TwinOutputs(kin.angle(x), speed, torque, torque / (area * arm), self.flow)

    def anchor(self, angle_deg: float) -> None:
        """Align the twin's position with a trusted measurement (valve at rest, sensor healthy)."""
        x = self.kin.position(math.radians(angle_deg))
        self.x = min(max(x, 0.0), self.stroke)
        self.anchored = True

    def set_spring(self, preloaded: bool) -> None:
        self.spring = self.spring_stroke if preloaded else 0.0
