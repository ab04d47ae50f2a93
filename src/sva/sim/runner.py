"""Run a scenario as fast as possible and build its report (documented in docs/scenarios.md).

One control period of a run: timed commands, the cycle driver, the timed events (sensor
faults, plant changes and plant faults, at absolute times or relative to the cycle), the ramp
updates, then :meth:`Actuator.step`. The report is built by :mod:`sva.sim.report`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

from sva.config.schema import RAD_TO_DEG
from sva.profile import Command, Refusal, State
from sva.sim.actuator import Actuator, Sample
from sva.sim.report import (
    REPORT_VERSION,
    CycleStats,
    RunLog,
    accumulate,
    build_report,
)
from sva.sim.scenario import (
    CycleSpec,
    PlantChange,
    PlantFault,
    RelTime,
    Scenario,
    TimedFault,
    Timing,
    get_param,
    set_param,
)

S = State
# Read every period (Final: a compiled build keeps them in C statics, not the module's dict).
_OPENING: Final = S.S10_OPENING
_CLOSING: Final = S.S9_CLOSING
__all__ = ["REPORT_VERSION", "RunResult", "Trace", "run_scenario"]


@dataclass(slots=True)
class Trace:
    """Samples kept for plotting (every ``trace_period``)."""

    t: list[float] = field(default_factory=list)
    position_true: list[float] = field(default_factory=list)
    position_sensor: list[float] = field(default_factory=list)
    position_twin: list[float] = field(default_factory=list)
    position: list[float] = field(default_factory=list)
    torque_true: list[float] = field(default_factory=list)
    torque_twin: list[float] = field(default_factory=list)
    torque_sensor: list[float] = field(default_factory=list)
    eta_open: list[float] = field(default_factory=list)
    eta_close: list[float] = field(default_factory=list)
    eta_open_var: list[float] = field(default_factory=list)
    eta_close_var: list[float] = field(default_factory=list)
    coulomb: list[float] = field(default_factory=list)
    state: list[int] = field(default_factory=list)
    position_source: list[int] = field(default_factory=list)
    torque_source: list[int] = field(default_factory=list)

    def add(self, sample: Sample) -> None:
        s, truth = sample
        self.t.append(s.t)
        self.position_true.append(truth.position)
        self.position_sensor.append(s.position_sensor)
        self.position_twin.append(s.position_twin)
        self.position.append(s.position)
        self.torque_true.append(truth.torque)
        self.torque_twin.append(s.torque_twin)
        self.torque_sensor.append(s.torque_sensor)
        self.eta_open.append(s.eta_open)
        self.eta_close.append(s.eta_close)
        self.eta_open_var.append(s.eta_open_var)
        self.eta_close_var.append(s.eta_close_var)
        self.coulomb.append(s.coulomb)
        self.state.append(int(s.state))
        self.position_source.append(int(s.position_source))
        self.torque_source.append(int(s.torque_source))


@dataclass(slots=True)
class RunResult:
    report: dict[str, Any]
    trace: Trace
    actuator: Actuator


class _Clock:
    """When each phase of each cycle happened: resolves times relative to the cycle."""

    def __init__(self) -> None:
        self.times: dict[tuple[int, str], float] = {}

    def mark(self, cycle: int, phase: str, t: float) -> None:
        self.times.setdefault((cycle, phase), t)

    def resolve(self, timing: Timing) -> float | None:
        """The absolute time of ``timing``, or None while its phase has not happened yet."""
        if isinstance(timing, RelTime):
            t = self.times.get((timing.cycle, timing.phase))
            return None if t is None else t + timing.offset
        return timing


class _CycleDriver:
    """Issues OPEN / CLOSE with dwells, reacting to the actuator reaching its end positions;
    marks each phase of each cycle on the clock."""

    def __init__(self, spec: CycleSpec, clock: _Clock, mid_deg: float,
                 refuse: Callable[[float, Command, Refusal], None]) -> None:
        self.spec = spec
        # The spec's values poll() reads every period, as plain attributes (a compiled build
        # reads those directly; the scenario's dataclasses stay Python).
        self._count = spec.count
        self._open_dwell, self._close_dwell = spec.open_dwell, spec.close_dwell
        self.phase = "wait_open"
        self.next_t = spec.start
        self.done = 0
        self.cycle = 0  # the cycle under way (1 = the first OPEN)
        self.clock = clock
        self.mid_deg = mid_deg
        self._mid = False
        self._refuse = refuse

    def _command(self, a: Actuator, cmd: Command) -> None:
        refusal = a.command(cmd)
        if refusal:
            self._refuse(a.t, cmd, Refusal(refusal))

    def poll(self, a: Actuator) -> None:
        count = self._count
        if count and self.done >= count and self.phase == "wait_open":
            return
        st, now, mark = a.state, a.t, self.clock.mark
        if self.phase == "wait_open" and now >= self.next_t - 1e-9:
            self.cycle += 1
            mark(self.cycle, "start-open", now)
            self._command(a, Command.OPEN)
            self.phase, self._mid = "opening", False
        elif self.phase == "opening":
            if st != _OPENING:
                self.next_t = now + self._open_dwell
                self.phase = "wait_close"
                mark(self.cycle, "end-open", now)
                mark(self.cycle, "rest-open", now + 0.5 * self._open_dwell)
            elif not self._mid and a.world.position >= self.mid_deg:
                self._mid = True
                mark(self.cycle, "mid-open", now)
        elif self.phase == "wait_close" and now >= self.next_t - 1e-9:
            mark(self.cycle, "start-close", now)
            self._command(a, Command.CLOSE)
            self.phase, self._mid = "closing", False
        elif self.phase == "closing":
            if st != _CLOSING:
                self.next_t = now + self._close_dwell
                self.phase = "wait_open"
                self.done += 1
                mark(self.cycle, "end-close", now)
                mark(self.cycle, "rest-close", now + 0.5 * self._close_dwell)
            elif not self._mid and a.world.position <= self.mid_deg:
                self._mid = True
                mark(self.cycle, "mid-close", now)


@dataclass(slots=True)
class _Ramp:
    param: str
    v0: float
    v1: float
    t0: float
    t1: float


class _PlantSchedule:
    """Plant parameters changing during the run: steps at once, ramps every ``period`` s.

    Rebuilding the plant model costs ~15 us (a control period ~70 us), so ramps are updated
    on a coarser grid than the control period; a ramp reaches its end value at the first
    update at or after its end.
    """

    def __init__(self, a: Actuator, period: float) -> None:
        self.a = a
        self.period = period
        self.active: list[_Ramp] = []
        self.next_update = math.inf
        self.changed: dict[str, Any] = {}  # param -> the value it has now

    def get(self, param: str) -> Any:
        return get_param(self.a.world.model.params, param)

    def set(self, param: str, value: Any) -> None:
        self.cancel(param)
        self._apply({param: value})

    def cancel(self, param: str) -> None:
        self.active = [r for r in self.active if r.param != param]

    def ramp(self, param: str, v0: float, v1: float, t0: float, t1: float) -> None:
        if t1 <= t0:
            self.set(param, v1)
            return
        self.set(param, v0)
        self.active.append(_Ramp(param, v0, v1, t0, t1))
        self.next_update = min(self.next_update, t0 + self.period)

    def poll(self, now: float) -> None:
        if now < self.next_update - 1e-9:
            return
        values = {}
        for r in self.active:
            done = now >= r.t1 - 1e-9  # exactly the end value, whatever the rounding of t
            values[r.param] = r.v1 if done else r.v0 + (r.v1 - r.v0) * (now - r.t0) / (
                r.t1 - r.t0)
        self.active = [r for r in self.active if now < r.t1 - 1e-9]
        self._apply(values)
        self.next_update = now + self.period if self.active else math.inf

    def _apply(self, values: dict[str, Any]) -> None:
        params = self.a.world.model.params
        for param, value in values.items():
            params = set_param(params, param, value)
        self.a.world.set_plant(params)
        self.changed.update(values)


class _Events:
    """Everything a scenario makes happen at a time: pending until its time resolves."""

    def __init__(self, a: Actuator, clock: _Clock, plant: _PlantSchedule, log: RunLog) -> None:
        self.a, self.clock, self.plant, self.log = a, clock, plant, log
        self.pending: list[tuple[Timing, Callable[[float], None]]] = []

    def at(self, timing: Timing, fire: Callable[[float], None]) -> None:
        self.pending.append((timing, fire))

    def poll(self, now: float) -> None:
        due = []
        for item in self.pending:
            t = self.clock.resolve(item[0])
            if t is not None and now >= t - 1e-9:
                due.append(item)
        for item in due:
            self.pending.remove(item)
            item[1](now)

    def _until(self, item: TimedFault | PlantFault, now: float,
               clear: Callable[[float], None]) -> None:
        if item.until is not None:
            self.at(item.until, clear)
        elif item.duration is not None:
            self.at(now + item.duration, clear)
        elif item.until_at is not None:
            self.at(item.until_at, clear)

    def sensor_fault(self, i: int, f: TimedFault) -> None:
        rec = self.log.sensor_fault(i, f)

        def clear(now: float) -> None:
            self.a.clear_fault(f.sensor)
            rec["t_cleared"] = now

        def inject(now: float) -> None:
            self.a.inject_fault(f.sensor, f.kind, f.value)
            rec["t_injected"] = now
            self._until(f, now, clear)
            rec["until"] = _end_time(f, now)

        self.at(f.start, inject)

    def plant_change(self, i: int, c: PlantChange) -> None:
        rec = self.log.plant_change(i, c)

        def begin(now: float) -> None:
            v0 = self.plant.get(c.param) if c.from_ is None or c.kind == "step" else c.from_
            t1 = now + c.length(now)
            self.plant.ramp(c.param, v0, c.to, now, t1)
            rec.update({"t_start": now, "t_end": t1, "from": v0})

        self.at(c.start, begin)

    def plant_fault(self, i: int, f: PlantFault) -> None:
        rec = self.log.plant_fault(i, f)
        param = "load.coulomb" if f.kind == "JAM" else "pump.coupled"
        before: list[Any] = []

        def clear(now: float) -> None:
            self.plant.set(param, before[0])
            rec["t_cleared"] = now

        def inject(now: float) -> None:
            before.append(self.plant.get(param))
            if f.kind == "JAM":
                self.plant.ramp(param, before[0], f.value, now, now + f.ramp)
            else:
                self.plant.set(param, False)
            rec["t_injected"] = now
            self._until(f, now, clear)

        self.at(f.start, inject)


def _end_time(f: TimedFault, now: float) -> float | None:
    """A fault's end as known at its injection (a relative end: not yet)."""
    if f.until is not None:
        return f.until
    return now + f.duration if f.duration is not None else None


def _setup(scenario: Scenario) -> tuple[Actuator, RunLog, _Events, _PlantSchedule,
                                        _CycleDriver | None]:
    a = Actuator(scenario.actuator)
    log = RunLog(a)
    clock = _Clock()
    plant = _PlantSchedule(a, scenario.plant_update_period)
    events = _Events(a, clock, plant, log)
    # Absolute times in time order first (the order faults were applied in before relative
    # times existed), then relative ones in file order.
    def order(item: Any) -> tuple[int, float]:
        t = item[1].start
        return (1, 0.0) if isinstance(t, RelTime) else (0, t)

    for i, f in sorted(enumerate(scenario.faults), key=order):
        events.sensor_fault(i, f)
    for i, c in enumerate(scenario.plant_changes):
        events.plant_change(i, c)
    for i, pf in enumerate(scenario.plant_faults):
        events.plant_fault(i, pf)
    cycle = None
    if scenario.cycle is not None:
        ctl = a.config.controller
        cycle = _CycleDriver(scenario.cycle, clock,
                             0.5 * (ctl.open_target_deg + ctl.close_target_deg), log.refused)
    return a, log, events, plant, cycle


def run_scenario(scenario: Scenario, progress: Callable[[float], None] | None = None
                 ) -> RunResult:
    """Run ``scenario`` faster than real time; returns the report, the trace and the actuator.

    ``progress`` (if given) is called with the simulated time about every simulated 10 s.

    The loop reads, every period, only what the report needs every period (the state, the
    sources, the twin against the plant) as floats from the firmware and the world; whole
    :class:`Sample` records (the firmware's Status with the truth) are built at the trace's
    resolution and while a sensor is faulty.
    """
    a, log, events, plant, cycle = _setup(scenario)
    trace = Trace()
    commands = sorted(scenario.commands, key=lambda c: c.t)
    cycles: list[CycleStats] = []
    cur: CycleStats | None = None
    ci = 0
    next_trace = 0.0
    steps = round(scenario.duration / a.dt)
    prev_state = a.state
    world = a.world
    fw = a.firmware
    pos_ch, tq_ch = fw.channels["position"], fw.channels["torque"]
    trace_period = scenario.trace_period
    report_every = max(1, round(10.0 / a.dt))
    opening, closing = S.S10_OPENING, S.S9_CLOSING
    wall0 = time.perf_counter()
    for k in range(steps):
        now = a.t
        while ci < len(commands) and commands[ci].t <= now + 1e-9:
            c = commands[ci]
            refusal = a.command(c.command, c.target)
            if refusal:
                log.refused(now, c.command, Refusal(refusal), "command")
            ci += 1
        if cycle is not None:
            cycle.poll(a)
        if events.pending:
            events.poll(now)
        if now >= plant.next_update - 1e-9:
            plant.poll(now)
        a.advance()
        if a.firmware is not fw:  # booted (or reset): its channels
            fw = a.firmware
            pos_ch, tq_ch = fw.channels["position"], fw.channels["torque"]
        # The common case (sensors trusted, nothing faulty) costs one test, not a call.
        sample = None  # built once a period at most (a faulty period on the trace needs it twice)
        if pos_ch.faulty or tq_ch.faulty or pos_ch.source or tq_ch.source or log.faulty_any:
            sample = a.sample
            log.watch(sample)
        t = world.t
        state = fw.fsm.state
        # Cycles start with each opening stroke.
        if state == opening and prev_state != opening and prev_state != closing:
            cur = CycleStats(len(cycles) + 1, t)
            cycles.append(cur)
        prev_state = state
        if cur is not None:
            out = world.outputs
            accumulate(cur, t, state, fw.fsm.since, out.angle * RAD_TO_DEG, out.stem_torque,
                       fw.twin.angle_deg, fw.published_twin_torque)
        if t >= next_trace - 1e-9:
            trace.add(a.sample if sample is None else sample)
            next_trace += trace_period
        if progress is not None and k % report_every == 0:
            progress(t)
    wall = time.perf_counter() - wall0
    log.plant_changed = dict(plant.changed)
    report = build_report(scenario, a, cycles, log, wall, steps)
    return RunResult(report, trace, a)
