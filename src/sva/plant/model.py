"""The plant ("Real Twin"): the SVA's physics as a pure step function ``step(x, u, model, dt)``.

State: piston position and speed, the oil stored in chambers A (opening side), B (closing side)
and the spring cylinder S, motor speed, and bookkeeping (oil taken from the compensator, pump
displacement delivered to the cylinder).

Integrator
----------
The chamber pressures are stiff (hydraulic natural frequency ~170 Hz against a 10 ms control
period), and the valve's Coulomb friction is set-valued.  Each step is a *linearly implicit
Euler* step of the coupled (p_A, p_B, p_S, v) system:

* the three pressure nodes form a chain A - B - S (pump leakage between A and B, damping orifice
  between B and S), so the implicit pressure equations are tridiagonal and are solved exactly
  (Thomas algorithm) for their dependence on the new piston speed, p' = P0 + P1 v';
* substituting into the momentum equation leaves one scalar equation in v' with Coulomb friction,
  solved exactly in the Moreau (stick/slip) sense;
* the oil stored in each volume is then updated with the flows evaluated at the new pressures,
  and pressures are recomputed from stored oil and geometry.

Because the state holds oil *volumes* (at reference density) and every flow leaves one volume and
enters another (or the compensator ledger), oil is conserved to rounding error whatever the step.
Implicit Euler is L-stable and adds no energy: unforced, the mechanical + hydraulic energy can only
decrease (tests check both, and accuracy against a 100x finer step).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sva.config.schema import BAR, DEG_TO_RAD, RPM, LoadParams, PlantParams
from sva.plant import friction
from sva.plant.kinematics import Kinematics


class PlantInput(NamedTuple):
    """What the controller drives: motor speed command and the valve block."""

    omega_cmd: float = 0.0  # rad/s, motor speed set-point
    blocking_open: bool = False  # pump ports connected to the cylinder
    solenoid_energised: bool = True  # fail-safe spring held (de-energised = ESD)
    preload: bool = False  # pump ports switched to compensator -> spring cylinder
    powered: bool = True


class PlantState(NamedTuple):
    t: float
    x: float  # m, piston position (0 at the closing stop)
    v: float  # m/s
    m_a: float  # m^3 of oil (reference density) in chamber A
    m_b: float
    m_s: float  # spring cylinder
    omega: float  # rad/s, motor / pump speed
    current: float  # A, motor current (algebraic output of the last step)
    rest: float  # s the valve has been at rest (static friction ageing)
    m_comp: float  # m^3 taken from (negative: returned to) the compensator
    displaced: float  # m^3, integral of D*omega while the pump feeds the cylinder
    leaked: float = 0.0  # m^3, integral of the pump's internal leakage while feeding the cylinder


class PlantOutputs(NamedTuple):
    angle: float  # rad
    speed: float  # rad/s (valve)
    p_a: float  # Pa absolute
    p_b: float
    p_s: float
    p_comp: float
    stem_torque: float  # Nm, hydraulic torque applied to the stem
    spring_position: float  # m of spring compression
    omega: float  # rad/s motor
    current: float


class PlantModel:
    """Derived constants of a :class:`PlantParams` (computed once; the step stays cheap)."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        p = params
        self.kin = Kinematics.from_params(p.kinematics, p.cylinder)
        self.area = p.cylinder.area
        self.stroke = p.cylinder.stroke
        self.beta = p.cylinder.bulk_modulus
        self.v0 = p.cylinder.dead_volume
        self.piston_mass = p.cylinder.piston_mass
        self.seal_viscous = p.cylinder.viscous
        self.disp = p.pump.displacement
        # What the pump delivers per radian of the motor: nothing through a broken coupling.
        self.disp_pump = p.pump.displacement if p.pump.coupled else 0.0
        self.g_leak = p.pump.leak_conductance
        self.g_leak_close = p.pump.leak_conductance_close
        self.eta_hm = p.pump.eta_hm
        self.tau = p.motor.time_constant
        self.omega_max = p.motor.max_speed_rpm * RPM
        self.kt = p.motor.torque_constant
        self.j_motor = p.motor.inertia
        self.b_motor = p.motor.viscous
        self.p_comp = p.environment.compensator_pressure
        self.p_cav = self.p_comp - p.environment.cavitation_margin_bar * BAR
        self.p_relief = self.p_comp + p.environment.relief_bar * BAR
        fs = p.failsafe
        self.a_s = fs.spring_area
        self.s_max = fs.spring_stroke
        self.k_spring = (fs.spring_force_max - fs.spring_force_min) / fs.spring_stroke
        self.p_s_lo = p.spring_relaxed_pressure
        self.p_s_hi = p.spring_full_pressure
        self.vs0 = fs.dead_volume
        self.c_s_lo = fs.dead_volume / self.beta
        self.c_s_free = fs.spring_area**2 / self.k_spring + fs.dead_volume / self.beta
        self.c_s_hi = (fs.dead_volume + fs.spring_area * fs.spring_stroke) / self.beta
        self.m_s_lo = fs.dead_volume * (1.0 + (self.p_s_lo - self.p_comp) / self.beta)
        self.m_s_hi = self.m_s_lo + self.c_s_free * (self.p_s_hi - self.p_s_lo)
        self.orifice_k = fs.orifice_cd * fs.orifice_area * math.sqrt(2.0 / fs.oil_density)
        self.orifice_dp_tr = fs.orifice_transition_bar * BAR
        self.g_vent = fs.vent_conductance
        self.preloaded_pressure = p.preloaded_pressure
        self.load = p.load  # (and its numbers, see the setter)
        self.valve_inertia = p.kinematics.valve_inertia
        #: exp(-dt / tau) of the motor's speed loop, per step length.
        self.decays: dict[float, float] = {}
        # The last step length's decay, kept out of the dict: every step has the same length.
        self.decay_dt = math.nan
        self.decay = 1.0
        self._held: tuple[float, float, float, tuple[float, float, float]] | None = None

    @property
    def load(self) -> LoadParams:
        return self._load

    @load.setter
    def load(self, load: LoadParams) -> None:
        # The load's numbers step() reads, as plain attributes (a compiled build reads those
        # directly; the configuration's dataclasses stay Python): what sva.plant.load computes
        # from them, the same operations on the same values. Set with the load, so that a
        # model given another load (a test jamming the valve) steps with it.
        self._load = load
        self.coulomb = load.coulomb
        self.seat_factor = load.seat_factor
        self.seat_width = load.seat_width_deg * DEG_TO_RAD  # (math.radians, exactly)
        self.proc_torque = load.process_torque
        self.load_viscous = load.viscous
        self.breakaway_ratio = load.breakaway_ratio
        self.dwell_time_constant = load.dwell_time_constant
        self._held = None  # (its memo holds the old load's friction)

    def running_friction(self, theta: float) -> float:
        """:func:`sva.plant.load.running_friction` of this model's load (the same law)."""
        return friction.load_running_friction(theta, self.coulomb, self.seat_factor,
                                              self.seat_width)

    def breakaway_friction(self, theta: float, rest_time: float) -> float:
        """:func:`sva.plant.load.breakaway_friction` of this model's load (the same number)."""
        return friction.breakaway_friction(self.running_friction(theta), self.breakaway_ratio,
                                           rest_time, self.dwell_time_constant)

    def held(self, x: float, m_a: float, m_b: float) -> tuple[float, float, float]:
        """For a piston held still at ``x`` with oil ``m_a``, ``m_b`` in the chambers:
        |net hydraulic + process force| (N), the torque arm and the running friction there,
        computed as :func:`step` computes them. Memoised for the last (x, m_a, m_b): a valve
        at rest asks for the same values every step."""
        h = self._held
        if h is not None and h[0] == x and h[1] == m_a and h[2] == m_b:
            return h[3]
        area = self.area
        pa = self.p_comp + self.beta * (m_a / (self.v0 + area * x) - 1.0)
        pb = self.p_comp + self.beta * (m_b / (self.v0 + area * (self.stroke - x)) - 1.0)
        arm = self.kin.arm(x)
        out = (abs(area * (pa - pb) + -self.proc_torque / arm), arm,
               self.running_friction(self.kin.angle(x)))
        self._held = (x, m_a, m_b, out)
        return out

    # ---- algebraic relations -----------------------------------------------------------
    def volume_a(self, x: float) -> float:
        return self.v0 + self.area * x

    def volume_b(self, x: float) -> float:
        return self.v0 + self.area * (self.stroke - x)

    def chamber_pressure(self, m: float, vol: float) -> float:
        return self.p_comp + self.beta * (m / vol - 1.0)

    def chamber_oil(self, p: float, vol: float) -> float:
        return vol * (1.0 + (p - self.p_comp) / self.beta)

    def spring_pressure(self, m_s: float) -> float:
        """Piecewise-linear p(M) of the spring cylinder (relaxed stop / free / full stop)."""
        if m_s < self.m_s_lo:
            return self.p_s_lo + (m_s - self.m_s_lo) / self.c_s_lo
        if m_s > self.m_s_hi:
            return self.p_s_hi + (m_s - self.m_s_hi) / self.c_s_hi
        return self.p_s_lo + (m_s - self.m_s_lo) / self.c_s_free

    def spring_compliance(self, m_s: float) -> float:
        if m_s < self.m_s_lo:
            return self.c_s_lo
        if m_s > self.m_s_hi:
            return self.c_s_hi
        return self.c_s_free

    def spring_oil(self, p: float) -> float:
        """Inverse of :meth:`spring_pressure`."""
        if p < self.p_s_lo:
            return self.m_s_lo + (p - self.p_s_lo) * self.c_s_lo
        if p > self.p_s_hi:
            return self.m_s_hi + (p - self.p_s_hi) * self.c_s_hi
        return self.m_s_lo + (p - self.p_s_lo) * self.c_s_free

    def spring_position(self, p_s: float) -> float:
        s = (p_s - self.p_s_lo) * self.a_s / self.k_spring
        return min(max(s, 0.0), self.s_max)

    def equivalent_mass(self, arm: float) -> float:
        return self.piston_mass + self.valve_inertia / (arm * arm)

    # ---- initial states ----------------------------------------------------------------
    def initial_state(self, angle_deg: float = 0.0, preloaded: bool = True,
                      dp: float = 0.0) -> PlantState:
        """At rest at ``angle_deg``, chambers at compensator pressure (+dp/2 on A, -dp/2 on B)."""
        theta = angle_deg * DEG_TO_RAD
        x = min(max(self.kin.position(theta), 0.0), self.stroke)
        pa = self.p_comp + 0.5 * dp
        pb = self.p_comp - 0.5 * dp
        ps = self.preloaded_pressure if preloaded else self.p_s_lo - BAR
        return PlantState(
            t=0.0, x=x, v=0.0,
            m_a=self.chamber_oil(pa, self.volume_a(x)),
            m_b=self.chamber_oil(pb, self.volume_b(x)),
            m_s=self.spring_oil(max(ps, self.p_comp)),
            omega=0.0, current=0.0, rest=1.0e3, m_comp=0.0, displaced=0.0)

    def outputs(self, s: PlantState) -> PlantOutputs:
        x = s.x
        pa = self.chamber_pressure(s.m_a, self.volume_a(x))
        pb = self.chamber_pressure(s.m_b, self.volume_b(x))
        ps = self.spring_pressure(s.m_s)
        arm = self.kin.arm(x)
        # Positional, in the field order (angle, speed, p_a, p_b, p_s, p_comp, stem_torque,
        # spring_position, omega, current): every control period, and the keyword
        # constructor of a NamedTuple costs several times more.
        return tuple.__new__(PlantOutputs, (
            self.kin.angle(x), s.v / arm, pa, pb, ps, self.p_comp, self.area * (pa - pb) * arm,
            self.spring_position(ps), s.omega, s.current))

    def total_oil(self, s: PlantState) -> float:
        """Oil in the actuator minus oil drawn from the compensator: invariant.

    Oil is counted in m^3 at compensator pressure (the reference density).
    """
        return s.m_a + s.m_b + s.m_s - s.m_comp

    def energy(self, s: PlantState) -> float:
        """Kinetic + spring + hydraulic (compression) energy relative to compensator pressure, J.

        Used to check that the integrator is passive; valid for the isothermal linear fluid
        p = beta*(M/V - 1) (energy of chamber oil = (p - p_c)^2 V / (2 beta)).
        """
        o = self.outputs(s)
        arm = self.kin.arm(s.x)
        kin = 0.5 * self.equivalent_mass(arm) * s.v * s.v
        hyd = sum((p - self.p_comp) ** 2 * vol / (2.0 * self.beta) for p, vol in
                  ((o.p_a, self.volume_a(s.x)), (o.p_b, self.volume_b(s.x))))
        spring = 0.5 * self.c_s_free * (o.p_s - self.p_comp) ** 2
        return kin + hyd + spring


def step(s: PlantState, u: PlantInput, m: PlantModel, dt: float) -> PlantState:
    """Advance the plant by dt (s). Pure: returns a new state, no side effects.

    (``m`` memoises what a valve held still keeps computing the same way, see
    :meth:`PlantModel.held`: a cache of this function's own intermediate values, so the
    result is the same number for number.)
    """
    omega, alpha = _motor(s.omega, u, m, dt)
    x, v = s.x, s.v
    blocking, preload = u.blocking_open, u.preload
    if v == 0.0 and not blocking and not preload and u.powered and u.solenoid_energised:
        held = _held(s, m, dt, omega, alpha)
        if held is not None:
            return held

    area = m.area
    va = m.v0 + area * x
    vb = m.v0 + area * (m.stroke - x)
    p_comp = m.p_comp
    pa = p_comp + m.beta * (s.m_a / va - 1.0)
    pb = p_comp + m.beta * (s.m_b / vb - 1.0)
    ps = m.spring_pressure(s.m_s)

    feeds_cylinder = blocking and not preload
    q_a, q_b, q_s, g_ab, g_bs, ge_a, ge_s = _topology(m, u, omega, pb, ps)

    kin = m.kin
    arm = kin.arm(x)
    f_proc = -m.proc_torque / arm  # towards closed
    theta = kin.angle(x)

    quiescent = (v == 0.0 and q_a == 0.0 and q_s == 0.0 and g_ab == 0.0 and g_bs == 0.0
                 and ge_a == 0.0 and ge_s == 0.0)
    if quiescent:
        f_static = m.breakaway_friction(theta, s.rest) / arm
        if abs(area * (pa - pb) + f_proc) <= f_static:
            return _stuck(s, m, dt, omega, alpha)

    p0a, p1a, p0b, p1b, p0s, p1s = _pressure_chain(
        m, s, dt, va, vb, pa, pb, ps, q_a, q_b, q_s, g_ab, g_bs, ge_a, ge_s)

    # Momentum with set-valued Coulomb friction (exact implicit solution).
    m_eq = m.piston_mass + m.valve_inertia / (arm * arm)  # equivalent_mass(arm)
    c_v = m.seal_viscous + m.load_viscous / (arm * arm)
    m_eff = m_eq + dt * (c_v - area * (p1a - p1b))
    drive = m_eq * v + dt * (area * (p0a - p0b) + f_proc)
    f_run = m.running_friction(theta) / arm
    f_lim = m.breakaway_friction(theta, s.rest) / arm if v == 0.0 else f_run
    v_new = 0.0 if abs(drive) <= dt * f_lim else (drive - math.copysign(dt * f_run, drive)) / m_eff
    x_new = x + dt * v_new
    if x_new <= 0.0:  # inelastic end stops
        x_new, v_new = 0.0, 0.0
    elif x_new >= m.stroke:
        x_new, v_new = m.stroke, 0.0

    pa_n = p0a + p1a * v_new
    pb_n = p0b + p1b * v_new
    ps_n = p0s + p1s * v_new
    q_ab = g_ab * (pa_n - pb_n)
    q_bs = g_bs * (pb_n - ps_n)
    from_comp_a = ge_a * (p_comp - pa_n)
    from_comp_s = q_s + ge_s * (p_comp - ps_n)
    rest = s.rest + dt if v_new == 0.0 else 0.0
    m_a = s.m_a + dt * (q_a + from_comp_a - q_ab)
    m_b = s.m_b + dt * (q_b + q_ab - q_bs)
    m_s = s.m_s + dt * (q_bs + from_comp_s)
    m_comp = s.m_comp + dt * (from_comp_a + from_comp_s)

    m_a, m_b, m_s, m_comp = _relieve(m, x_new, m_a, m_b, m_s, m_comp)

    dp_pump = (pa_n - pb_n) if feeds_cylinder else (ps_n - p_comp) if preload else 0.0
    displaced = s.displaced + (dt * m.disp_pump * omega if feeds_cylinder else 0.0)
    leaked = s.leaked + dt * abs(q_ab)
    return _state(s.t + dt, x_new, v_new, m_a, m_b, m_s, omega,
                  _current(m, omega, alpha, dp_pump), rest, m_comp, displaced, leaked)


def _motor(omega0: float, u: PlantInput, m: PlantModel, dt: float) -> tuple[float, float]:
    """Motor: exact update of the first-order speed loop; (omega, its mean acceleration)."""
    wc = 0.0
    if u.powered:
        wc = min(max(u.omega_cmd, -m.omega_max), m.omega_max)
    if dt == m.decay_dt:
        decay = m.decay
    else:
        known = m.decays.get(dt)
        if known is None:
            known = m.decays[dt] = math.exp(-dt / m.tau)
        m.decay_dt, m.decay = dt, known
        decay = known
    omega = wc + (omega0 - wc) * decay
    return omega, (omega - omega0) / dt


def _held(s: PlantState, m: PlantModel, dt: float, omega: float, alpha: float
          ) -> PlantState | None:
    """The step of a piston held still by the valve block (most of a dwell), or None if the
    trapped pressures break the static friction (then the full step follows).

    Held (blocking closed, no preload, spring held, powered): no pump flow and no
    conductance, the quiescent case of :func:`step` with a topology of zeros. The force of
    the unchanged oil at the unchanged x is memoised (:meth:`PlantModel.held`)."""
    force, arm, running = m.held(s.x, s.m_a, s.m_b)
    f_static = friction.breakaway_friction(running, m.breakaway_ratio, s.rest,
                                           m.dwell_time_constant) / arm
    if not force <= f_static:  # (not '>': a NaN force takes the full step, as before)
        return None
    return _stuck(s, m, dt, omega, alpha)


def _stuck(s: PlantState, m: PlantModel, dt: float, omega: float, alpha: float) -> PlantState:
    """The step of a piston blocked and stuck (held, or quiescent in :func:`step`): no flow,
    no motion, the oil and so the pressures exactly unchanged, one step longer at rest."""
    return _state(s.t + dt, s.x, 0.0, s.m_a, s.m_b, s.m_s, omega,
                  _current(m, omega, alpha, 0.0), s.rest + dt, s.m_comp, s.displaced, s.leaked)


def _state(*fields: float) -> PlantState:
    """A PlantState from its fields in order: positional, without the keyword
    constructor's cost (about 0.8 us, twice per control period)."""
    return tuple.__new__(PlantState, fields)


def _topology(m: PlantModel, u: PlantInput, omega: float, pb: float, ps: float
              ) -> tuple[float, float, float, float, float, float, float]:
    """The hydraulic topology the valve block sets: pump flows into (A, B, S) and the
    conductances (A-B pump leakage, B-S damping orifice, A vent, S pump leakage)."""
    feeds_cylinder = u.blocking_open and not u.preload
    released = not u.solenoid_energised or not u.powered
    q_a = q_b = q_s = 0.0
    g_ab = g_bs = ge_a = ge_s = 0.0
    if feeds_cylinder:
        q_a = m.disp_pump * omega
        q_b = -q_a
        # The leak path of the pump depends on the way it turns (closing: omega < 0).
        g_ab = m.g_leak if omega >= 0.0 else m.g_leak_close
    elif u.preload and not released:
        q_s = m.disp_pump * omega  # from the compensator into the spring cylinder
        ge_s = m.g_leak  # pump leakage back to the compensator
    if released:
        dps = ps - pb
        g_bs = m.orifice_k / math.sqrt(abs(dps) + m.orifice_dp_tr)
        ge_a = m.g_vent
    return q_a, q_b, q_s, g_ab, g_bs, ge_a, ge_s


def _pressure_chain(m: PlantModel, s: PlantState, dt: float, va: float, vb: float,
                    pa: float, pb: float, ps: float, q_a: float, q_b: float, q_s: float,
                    g_ab: float, g_bs: float, ge_a: float, ge_s: float
                    ) -> tuple[float, float, float, float, float, float]:
    """Solve the implicit A-B-S pressure chain for p' = P0 + P1 * v' (each chamber).

    ``pa, pb, ps`` = the pressures now, ``q_*`` = pump flows into A, B, S, ``g_ab, g_bs,
    ge_a, ge_s`` = conductances (A-B leakage, B-S orifice, A-vent, S-compensator). Returns
    (P0a, P1a, P0b, P1b, P0s, P1s).
    """
    p_comp = m.p_comp
    area = m.area
    # Linearised implicit pressure equations: row i is
    #   d_i p_i' + off-diagonals = p_i + a_i (q_i + ge_i pe_i) + w_i v'
    a_a = dt * m.beta / va
    a_b = dt * m.beta / vb
    a_s = dt / m.spring_compliance(s.m_s)
    w_a = -dt * m.beta * s.m_a / (va * va) * area  # d p_a / d v' through the volume change
    w_b = dt * m.beta * s.m_b / (vb * vb) * area
    d_a = 1.0 + a_a * (ge_a + g_ab)
    u_a = -a_a * g_ab
    l_b = -a_b * g_ab
    d_b = 1.0 + a_b * (g_ab + g_bs)
    u_b = -a_b * g_bs
    l_s = -a_s * g_bs
    d_s = 1.0 + a_s * (ge_s + g_bs)
    r_a = pa + a_a * (q_a + ge_a * p_comp)
    r_b = pb + a_b * q_b
    r_s = ps + a_s * (q_s + ge_s * p_comp)
    # Thomas algorithm, for the constant part (r) and the v'-coefficient (w) at once.
    c1 = u_a / d_a
    r1 = r_a / d_a
    w1 = w_a / d_a
    den_b = d_b - l_b * c1
    c2 = u_b / den_b
    r2 = (r_b - l_b * r1) / den_b
    w2 = (w_b - l_b * w1) / den_b
    den_s = d_s - l_s * c2
    p0s = (r_s - l_s * r2) / den_s
    p1s = -l_s * w2 / den_s
    p0b = r2 - c2 * p0s
    p1b = w2 - c2 * p1s
    p0a = r1 - c1 * p0b
    p1a = w1 - c1 * p1b
    return p0a, p1a, p0b, p1b, p0s, p1s


def _relieve(m: PlantModel, x: float, m_a: float, m_b: float, m_s: float, m_comp: float
             ) -> tuple[float, float, float, float]:
    """Anti-cavitation check valves and the relief valve exchange oil with the compensator."""
    m_a, m_comp = _limit(m, m_a, m.volume_a(x), m_comp)
    m_b, m_comp = _limit(m, m_b, m.volume_b(x), m_comp)
    ps_chk = m.spring_pressure(m_s)
    if ps_chk < m.p_cav or ps_chk > m.p_relief:
        add = m.spring_oil(m.p_cav if ps_chk < m.p_cav else m.p_relief) - m_s
        m_s += add
        m_comp += add
    return m_a, m_b, m_s, m_comp


def _limit(m: PlantModel, oil: float, vol: float, m_comp: float) -> tuple[float, float]:
    p = m.p_comp + m.beta * (oil / vol - 1.0)
    if p < m.p_cav:
        new = m.chamber_oil(m.p_cav, vol)
    elif p > m.p_relief:
        new = m.chamber_oil(m.p_relief, vol)
    else:
        return oil, m_comp
    return new, m_comp + (new - oil)


def _current(m: PlantModel, omega: float, alpha: float, dp_pump: float) -> float:
    # A broken coupling leaves the motor its own inertia and drag (the pump rotor's inertia is
    # in j_motor too: a small error, kept so that the motor's speed loop does not change).
    torque = m.j_motor * alpha + m.b_motor * omega + m.disp_pump * dp_pump / m.eta_hm
    return torque / m.kt
