"""The report of a scenario run (JSON; every key documented in docs/scenarios.md).

:class:`RunLog` collects, while the run goes, what the report needs beyond the actuator's own
records: the injected faults and plant changes with their resolved times, refused commands,
the time each measurement spent on the twin and the sensor's bias at each detection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sva.config.loader import to_plain
from sva.firmware.supervision import STROKE_STATES
from sva.profile import Command, Refusal, SensorFlags, Source, State
from sva.sim.actuator import Actuator, Sample, StrokeRecord
from sva.sim.scenario import PlantChange, PlantFault, Scenario, TimedFault

S = State
REPORT_VERSION = 2
FAULTY = int(SensorFlags.FAULTY)
COMPLETED = ("S4_CLOSED", "S5_OPEN", "S6_HOLDING")

#: The torque comparison (paper Fig. 8) takes steady motion only: a second after the start of
#: the stroke, away from the seats.
TORQUE_SETTLE_S = 1.0
TORQUE_WINDOW_DEG = (6.0, 84.0)


@dataclass(slots=True)
class CycleStats:
    index: int
    t_start: float
    max_angle_diff: float = 0.0
    t_max_angle_diff: float = 0.0
    torque_n: int = 0
    torque_plant_sum: float = 0.0
    torque_twin_sum: float = 0.0
    torque_absdiff_sum: float = 0.0
    torque_absdiff_max: float = 0.0


def accumulate(c: CycleStats, t: float, state: State, since: float, true_deg: float,
               true_torque: float, twin_deg: float, twin_torque: float) -> None:
    """One period of a cycle: the twin against the plant (floats: it runs every period)."""
    diff = abs(true_deg - twin_deg)
    if diff > c.max_angle_diff:
        c.max_angle_diff = diff
        c.t_max_angle_diff = t
    if state in STROKE_STATES and t - since >= TORQUE_SETTLE_S \
            and TORQUE_WINDOW_DEG[0] <= true_deg <= TORQUE_WINDOW_DEG[1]:
        d = abs(true_torque - twin_torque)
        c.torque_n += 1
        c.torque_plant_sum += abs(true_torque)
        c.torque_twin_sum += abs(twin_torque)
        c.torque_absdiff_sum += d
        if d > c.torque_absdiff_max:
            c.torque_absdiff_max = d


class RunLog:
    """What happened during a run that the report needs (filled in by the runner)."""

    def __init__(self, a: Actuator) -> None:
        self.dt = a.dt
        self.faults: dict[int, dict[str, Any]] = {}
        self.changes: dict[int, dict[str, Any]] = {}
        self.plant_faults: dict[int, dict[str, Any]] = {}
        self.refusals: list[dict[str, Any]] = []
        self.on_twin = {"position": 0.0, "torque": 0.0}
        self.bias: dict[str, list[tuple[float, float]]] = {"position": [], "torque": []}
        self.plant_changed: dict[str, Any] = {}
        self._faulty = {"position": False, "torque": False}
        self.faulty_any = False  # a sensor is declared faulty (watch() must see it recover)

    def sensor_fault(self, i: int, f: TimedFault) -> dict[str, Any]:
        rec = {"index": i, "sensor": f.sensor, "kind": f.kind.name, "value": f.value,
               "failure": f.is_failure, "t_injected": None, "until": f.until,
               "t_cleared": None}
        self.faults[i] = rec
        return rec

    def plant_change(self, i: int, c: PlantChange) -> dict[str, Any]:
        rec = {"index": i, "param": c.param, "kind": c.kind, "from": c.from_, "to": c.to,
               "t_start": None, "t_end": None}
        self.changes[i] = rec
        return rec

    def plant_fault(self, i: int, f: PlantFault) -> dict[str, Any]:
        rec = {"index": i, "kind": f.kind, "value": f.value, "ramp_s": f.ramp,
               "t_injected": None, "t_cleared": None}
        self.plant_faults[i] = rec
        return rec

    def refused(self, t: float, cmd: Command, refusal: Refusal, by: str = "cycle") -> None:
        self.refusals.append({"t": t, "command": cmd.name, "refusal": refusal.name, "by": by})

    def watch(self, sample: Sample) -> None:
        """Per period: time on the twin, and the sensor's bias when it is declared faulty."""
        s, truth = sample
        if s.position_source:
            self.on_twin["position"] += self.dt
        if s.torque_source:
            self.on_twin["torque"] += self.dt
        pf = bool(s.position_flags & FAULTY)
        if pf != self._faulty["position"]:
            self._faulty["position"] = pf
            if pf:
                self.bias["position"].append((s.t, s.position_sensor - truth.position))
        tf = bool(s.torque_flags & FAULTY)
        if tf != self._faulty["torque"]:
            self._faulty["torque"] = tf
            if tf:
                self.bias["torque"].append((s.t, s.torque_sensor - truth.torque))
        self.faulty_any = pf or tf

    def bias_at(self, sensor: str, t: float) -> float | None:
        return next((b for tb, b in self.bias.get(sensor, ()) if abs(tb - t) < 1e-6), None)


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
        "coulomb_estimate_nm": r.coulomb_estimate, "coulomb_true_nm": r.coulomb_true,
        "coulomb_error_nm": r.coulomb_estimate - r.coulomb_true,
    }


def _cycles(cycles: list[CycleStats], strokes: list[dict[str, Any]], a: Actuator
            ) -> list[dict[str, Any]]:
    out = []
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
        n = c.torque_n
        entry["torque"] = {
            "samples": n,
            "plant_mean_abs_nm": c.torque_plant_sum / n if n else None,
            "twin_mean_abs_nm": c.torque_twin_sum / n if n else None,
            "mean_abs_diff_nm": c.torque_absdiff_sum / n if n else None,
            "max_abs_diff_nm": c.torque_absdiff_max if n else None,
        }
        out.append(entry)
    return out


def _after(strokes: list[dict[str, Any]], t0: float | None, key: str = "t_end"
           ) -> dict[str, Any]:
    """The strokes that ended (``key="t_start"``: began) at or after ``t0``: how they ended.

    Per fault, the stroke the fault struck in counts: it ended after the fault."""
    after = [s for s in strokes if t0 is not None and s[key] >= t0 - 1e-9]
    return {
        "strokes": len(after),
        "max_abs_plant_target_error_deg": max(
            (abs(x["plant_target_error_deg"]) for x in after), default=None),
        "all_completed": all(x["end_state"] in COMPLETED for x in after),
        "any_s11": any(x["end_state"] == S.S11_FAULT.name for x in after),
    }


def _label(section: str, rec: dict[str, Any]) -> str:
    what = f"{rec['sensor']} {rec['kind']}" if "sensor" in rec else rec["kind"]
    return f"{section}[{rec['index']}] {what}"


def _active(rec: dict[str, Any], t: float, end: float, grace: float) -> bool:
    """Inside the fault's window: from its injection to its clear (or the end) + ``grace``."""
    t0 = rec["t_injected"]
    if t0 is None or t < t0 - 1e-9:
        return False
    t1 = rec["t_cleared"] if rec["t_cleared"] is not None else end
    return t <= t1 + grace + 1e-9


def _detections(a: Actuator, log: RunLog, grace: float) -> list[dict[str, Any]]:
    """Every redundancy event, attributed to the failure whose window it falls in (the latest
    injected), or a false alarm (with the faults active at the time, if any)."""
    end = a.t
    out: list[dict[str, Any]] = []
    last: dict[str, dict[str, Any]] = {}  # sensor -> its latest detection
    for e in a.redundancy_events():
        entry: dict[str, Any] = {"t": e.t, "sensor": e.sensor, "kind": e.kind,
                                 "detectors": list(e.detectors), "fault": None,
                                 "false_alarm": False}
        if e.kind == "fault":
            mine = [f for f in log.faults.values() if f["sensor"] == e.sensor and f["failure"]
                    and _active(f, e.t, end, grace)]
            if mine:
                entry["fault"] = max(mine, key=lambda f: f["t_injected"])["index"]
            else:
                entry["false_alarm"] = True
                entry["during"] = [
                    _label(sec, f) for sec, recs in (("faults", log.faults),
                                                     ("plant_faults", log.plant_faults))
                    for f in recs.values() if _active(f, e.t, end, grace)]
            entry["bias_at_detection"] = log.bias_at(e.sensor, e.t)
            last[e.sensor] = entry
        elif e.sensor in last:
            entry["fault"] = last[e.sensor]["fault"]
            entry["false_alarm"] = last[e.sensor]["false_alarm"]
        out.append(entry)
    return out


def _fault_entries(log: RunLog, detections: list[dict[str, Any]],
                   strokes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for i in sorted(log.faults):
        f = log.faults[i]
        mine = [d for d in detections if d["fault"] == i and d["kind"] == "fault"]
        rec = [d for d in detections if d["fault"] == i and d["kind"] == "recovered"]
        first = mine[0] if mine else None
        t0 = f["t_injected"]
        out.append({
            **f,
            "t_detected": first["t"] if first else None,
            "latency_s": first["t"] - t0 if first else None,
            "detectors": first["detectors"] if first else [],
            "bias_at_detection": first["bias_at_detection"] if first else None,
            "t_recovered": rec[0]["t"] if rec else None,
            "detections": [d["t"] for d in mine], "recoveries": [d["t"] for d in rec],
            "after": _after(strokes, t0),
        })
    return out


def _tracking(strokes: list[dict[str, Any]]) -> dict[str, Any]:
    eta = [abs(s["eta_error_pct"]) for s in strokes if s["eta_error_pct"] is not None]
    fr = [abs(s["coulomb_error_nm"]) for s in strokes]
    return {"eta_max_abs_error_pct": max(eta, default=None),
            "eta_last_abs_error_pct": eta[-1] if eta else None,
            "coulomb_max_abs_error_nm": max(fr, default=None),
            "coulomb_last_abs_error_nm": fr[-1] if fr else None}


def _final(a: Actuator, log: RunLog) -> dict[str, Any]:
    s = a.status
    return {
        "t": s.t, "state": s.state.name,
        "position_source": Source(s.position_source).name.lower(),
        "torque_source": Source(s.torque_source).name.lower(),
        "eta_open": s.eta_open, "eta_open_var": s.eta_open_var,
        "eta_close": s.eta_close, "eta_close_var": s.eta_close_var,
        "coulomb_nm": s.coulomb, "coulomb_var": s.coulomb_var,
        "process_torque_nm": s.process_torque, "process_torque_var": s.process_torque_var,
        "estimator_frozen": {"open": bool(s.estimator_flags & 1),
                             "close": bool(s.estimator_flags & 2),
                             "friction": bool(s.estimator_flags & 4)},
        "plant_changed": dict(log.plant_changed),
    }


def build_report(sc: Scenario, a: Actuator, cycles: list[CycleStats], log: RunLog,
                 wall: float, steps: int) -> dict[str, Any]:
    cfg = a.config.controller
    travel = cfg.open_target_deg - cfg.close_target_deg
    strokes = [_stroke_dict(r, travel) for r in a.strokes]
    detections = _detections(a, log, a.config.detector.recovery_time)
    faults = _fault_entries(log, detections, strokes)
    false_alarms = [{"t": d["t"], "sensor": d["sensor"], "detectors": d["detectors"],
                     "during": d["during"], "bias_at_detection": d["bias_at_detection"]}
                    for d in detections if d["kind"] == "fault" and d["false_alarm"]]
    injected = [f["t_injected"] for f in faults if f["t_injected"] is not None]
    injected += [f["t_injected"] for f in log.plant_faults.values()
                 if f["t_injected"] is not None]
    plant_faults = [{**f, "after": _after(strokes, f["t_injected"])}
                    for _, f in sorted(log.plant_faults.items())]
    after_first = _after(strokes, min(injected, default=None), "t_start")
    del after_first["any_s11"]
    sensors = {}
    for name in ("position", "torque"):
        mine = [d for d in detections if d["sensor"] == name]
        sensors[name] = {
            "detections": sum(d["kind"] == "fault" for d in mine),
            "recoveries": sum(d["kind"] == "recovered" for d in mine),
            "false_alarms": sum(d["kind"] == "fault" and d["false_alarm"] for d in mine),
            "time_on_twin_s": log.on_twin[name],
            "fraction_on_twin": log.on_twin[name] / sc.duration}
    return {
        "report_version": REPORT_VERSION,
        "scenario": sc.name, "description": sc.description,
        "duration_s": sc.duration, "control_period_s": a.dt,
        "plant_substeps": a.n_sub, "steps": steps, "seed": a.config.seed,
        "wall_time_s": wall, "real_time_factor": sc.duration / wall if wall > 0 else math.inf,
        "cycles": _cycles(cycles, strokes, a),
        "strokes": strokes,
        "faults": faults,
        "plant_changes": [c for _, c in sorted(log.changes.items())],
        "plant_faults": plant_faults,
        "detections": detections,
        "false_alarms": false_alarms,
        "false_alarms_per_hour": 3600.0 * len(false_alarms) / sc.duration,
        "sensors": sensors,
        "refusals": log.refusals,
        "tracking": _tracking(strokes),
        "after_first_fault": after_first,
        "final": _final(a, log),
        "transitions": [{"t": t, "transition": tr.name, "to": tr.target.name}
                        for t, tr in a.transitions],
        "config": to_plain(a.config),
    }
