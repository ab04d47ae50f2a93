"""Run a scenario as fast as possible and build its report (documented in docs/report.md)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from sva.config.loader import to_plain
from sva.profile import Command, Source, State
from sva.sim.actuator import Actuator, Sample, StrokeRecord
from sva.sim.scenario import Scenario

S = State
REPORT_VERSION = 1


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
    coulomb: list[float] = field(default_factory=list)
    state: list[int] = field(default_factory=list)
    position_source: list[int] = field(default_factory=list)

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
        self.coulomb.append(s.coulomb)
        self.state.append(int(s.state))
        self.position_source.append(int(s.position_source))


@dataclass(slots=True)
class _CycleStats:
    index: int
    t_start: float
    max_angle_diff: float = 0.0
    t_max_angle_diff: float = 0.0
    torque_n: int = 0
    torque_plant_sum: float = 0.0
    torque_twin_sum: float = 0.0
    torque_absdiff_sum: float = 0.0
    torque_absdiff_max: float = 0.0


@dataclass(slots=True)
class RunResult:
    report: dict[str, Any]
    trace: Trace
    actuator: Actuator


class _CycleDriver:
    """Issues OPEN / CLOSE with dwells, reacting to the actuator reaching its end positions."""

    def __init__(self, spec: Any) -> None:
        self.spec = spec
        self.phase = "wait_open"
        self.next_t = spec.start
        self.done = 0

    def poll(self, a: Actuator) -> None:
        spec = self.spec
        if spec.count and self.done >= spec.count and self.phase == "wait_open":
            return
        st = a.state
        if self.phase == "wait_open" and a.t >= self.next_t - 1e-9:
            a.command(Command.OPEN)
            self.phase = "opening"
        elif self.phase == "opening" and st != S.S10_OPENING:
            self.next_t = a.t + spec.open_dwell
            self.phase = "wait_close"
        elif self.phase == "wait_close" and a.t >= self.next_t - 1e-9:
            a.command(Command.CLOSE)
            self.phase = "closing"
        elif self.phase == "closing" and st != S.S9_CLOSING:
            self.next_t = a.t + spec.close_dwell
            self.phase = "wait_open"
            self.done += 1


def run_scenario(scenario: Scenario) -> RunResult:
    """Run ``scenario`` faster than real time; returns the report, the trace and the actuator."""
    a = Actuator(scenario.actuator)
    trace = Trace()
    commands = sorted(scenario.commands, key=lambda c: c.t)
    fault_on = sorted(scenario.faults, key=lambda f: f.t)
    fault_off = sorted((f for f in scenario.faults if f.until is not None),
                       key=lambda f: f.until or 0.0)
    cycle = _CycleDriver(scenario.cycle) if scenario.cycle is not None else None
    injected: list[dict[str, Any]] = []
    cycles: list[_CycleStats] = []
    cur: _CycleStats | None = None
    ci = fi = fo = 0
    next_trace = 0.0
    steps = round(scenario.duration / a.dt)
    prev_state = a.state
    wall0 = time.perf_counter()
    for _ in range(steps):
        now = a.t
        while ci < len(commands) and commands[ci].t <= now + 1e-9:
            c = commands[ci]
            a.command(c.command, c.target)
            ci += 1
        while fi < len(fault_on) and fault_on[fi].t <= now + 1e-9:
            f = fault_on[fi]
            a.inject_fault(f.sensor, f.kind, f.value)
            injected.append({"sensor": f.sensor, "kind": f.kind.name, "value": f.value,
                             "t_injected": now, "until": f.until})
            fi += 1
        while fo < len(fault_off) and (fault_off[fo].until or 0.0) <= now + 1e-9:
            a.clear_fault(fault_off[fo].sensor)
            fo += 1
        if cycle is not None:
            cycle.poll(a)
        sample = a.step()
        s = sample.status
        # Cycles start with each opening stroke.
        if s.state == S.S10_OPENING and prev_state != S.S10_OPENING and \
                prev_state != S.S9_CLOSING:
            cur = _CycleStats(len(cycles) + 1, s.t)
            cycles.append(cur)
        prev_state = s.state
        if cur is not None:
            _accumulate(cur, sample, a)
        if s.t >= next_trace - 1e-9:
            trace.add(sample)
            next_trace += scenario.trace_period
    wall = time.perf_counter() - wall0
    report = _report(scenario, a, cycles, injected, wall, steps)
    return RunResult(report, trace, a)


#: The torque comparison (paper Fig. 8) takes steady motion only: a second after the start of
#: the stroke, away from the seats.
TORQUE_SETTLE_S = 1.0
TORQUE_WINDOW_DEG = (6.0, 84.0)


def _accumulate(c: _CycleStats, sample: Sample, a: Actuator) -> None:
    s, truth = sample
    diff = abs(truth.position - s.position_twin)
    if diff > c.max_angle_diff:
        c.max_angle_diff = diff
        c.t_max_angle_diff = s.t
    lo, hi = TORQUE_WINDOW_DEG
    if s.state in (S.S9_CLOSING, S.S10_OPENING) and \
            s.t - a.firmware.fsm.since >= TORQUE_SETTLE_S and lo <= truth.position <= hi:
        d = abs(truth.torque - s.torque_twin)
        c.torque_n += 1
        c.torque_plant_sum += abs(truth.torque)
        c.torque_twin_sum += abs(s.torque_twin)
        c.torque_absdiff_sum += d
        c.torque_absdiff_max = max(c.torque_absdiff_max, d)


def _stroke_dict(r: StrokeRecord, travel: float) -> dict[str, Any]:
    return {
        "kind": r.kind, "t_start": r.t_start, "t_end": r.t_end, "target_deg": r.target,
        "end_state": r.end_state, "plant_end_deg": r.plant_end, "twin_end_deg": r.twin_end,
        "sensor_end_deg": r.sensor_end, "feedback_end_deg": r.feedback_end,
        "feedback_source": r.feedback_source,
        "plant_target_error_deg": r.plant_end - r.target,
        "eos_diff_deg": r.twin_end - r.plant_end,
        "eos_diff_pct_of_stroke": 100.0 * abs(r.twin_end - r.plant_end) / travel,
        "eta_estimate": r.eta_estimate, "eta_variance": r.eta_variance,
        "eta_true_rated": r.eta_true_rated, "eta_true_stroke": r.eta_true_stroke,
        "eta_error_pct": 100.0 * (r.eta_estimate - r.eta_true_rated) / r.eta_true_rated
        if r.eta_true_rated else None,
    }


def _report(sc: Scenario, a: Actuator, cycles: list[_CycleStats],
            injected: list[dict[str, Any]], wall: float, steps: int) -> dict[str, Any]:
    cfg = a.config.controller
    travel = cfg.open_target_deg - cfg.close_target_deg
    strokes = [_stroke_dict(r, travel) for r in a.strokes]
    cyc_out = []
    for i, c in enumerate(cycles):
        t_end = cycles[i + 1].t_start if i + 1 < len(cycles) else a.t
        # A stroke starts at its command, one period before the first S10 snapshot.
        lo, hi = c.t_start - a.dt - 1e-9, t_end - a.dt - 1e-9
        mine = [s for s in strokes if lo <= s["t_start"] < hi]
        entry: dict[str, Any] = {
            "index": c.index, "t_start": c.t_start, "t_end": t_end,
            "max_angle_diff_deg": c.max_angle_diff, "t_max_angle_diff": c.t_max_angle_diff,
        }
        for kind in ("open", "close"):
            ss = [s for s in mine if s["kind"] == kind]
            entry[kind] = ss[-1] if ss else None
        entry["torque"] = {
            "samples": c.torque_n,
            "plant_mean_abs_nm": c.torque_plant_sum / c.torque_n if c.torque_n else None,
            "twin_mean_abs_nm": c.torque_twin_sum / c.torque_n if c.torque_n else None,
            "mean_abs_diff_nm": c.torque_absdiff_sum / c.torque_n if c.torque_n else None,
            "max_abs_diff_nm": c.torque_absdiff_max if c.torque_n else None,
        }
        cyc_out.append(entry)
    events = a.redundancy_events()
    faults_out = []
    for f in injected:
        det = next((e for e in events if e.sensor == f["sensor"] and e.kind == "fault"
                    and e.t >= f["t_injected"] - 1e-9), None)
        rec = next((e for e in events if e.sensor == f["sensor"] and e.kind == "recovered"
                    and det is not None and e.t > det.t), None)
        faults_out.append({**f,
                           "t_detected": det.t if det else None,
                           "latency_s": (det.t - f["t_injected"]) if det else None,
                           "detectors": list(det.detectors) if det else [],
                           "t_recovered": rec.t if rec else None})
    false_alarms = [
        {"t": e.t, "sensor": e.sensor, "detectors": list(e.detectors)} for e in events
        if e.kind == "fault" and not any(
            f["sensor"] == e.sensor and f["t_injected"] <= e.t + 1e-9 and (
                f["until"] is None or e.t <= f["until"] + a.config.detector.stuck_window + 1.0)
            for f in injected)]
    first_fault = min((f["t_injected"] for f in injected), default=None)
    after = [s for s in strokes if first_fault is not None and s["t_start"] >= first_fault]
    s = a.status
    return {
        "report_version": REPORT_VERSION,
        "scenario": sc.name, "description": sc.description,
        "duration_s": sc.duration, "control_period_s": a.dt,
        "plant_substeps": a.n_sub, "steps": steps, "seed": a.config.seed,
        "wall_time_s": wall, "real_time_factor": sc.duration / wall if wall > 0 else math.inf,
        "cycles": cyc_out,
        "strokes": strokes,
        "faults": faults_out,
        "false_alarms": false_alarms,
        "after_first_fault": {
            "strokes": len(after),
            "max_abs_plant_target_error_deg": max(
                (abs(x["plant_target_error_deg"]) for x in after), default=None),
            "all_completed": all(x["end_state"] in ("S4_CLOSED", "S5_OPEN", "S6_HOLDING")
                                 for x in after),
        },
        "final": {
            "t": s.t, "state": s.state.name,
            "position_source": Source(s.position_source).name.lower(),
            "eta_open": s.eta_open, "eta_open_var": s.eta_open_var,
            "eta_close": s.eta_close, "eta_close_var": s.eta_close_var,
            "coulomb_nm": s.coulomb, "coulomb_var": s.coulomb_var,
            "process_torque_nm": s.process_torque, "process_torque_var": s.process_torque_var,
            "estimator_frozen": {"open": bool(s.estimator_flags & 1),
                                 "close": bool(s.estimator_flags & 2),
                                 "friction": bool(s.estimator_flags & 4)},
        },
        "transitions": [{"t": t, "transition": tr.name, "to": tr.target.name}
                        for t, tr in a.transitions],
        "config": to_plain(a.config),
    }
