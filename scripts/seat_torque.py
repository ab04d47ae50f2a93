"""Sensor-vs-twin torque where the valve works hardest: at rest on each seat and in the seat zones.

The report of ``svasim run`` compares torques in steady motion only (6..84 deg, paper Fig. 8);
this script runs the same scenario (its cycle, its configuration, its seed) and measures what
a substituted torque would be wrong by near the seats::

    PYTHONPATH=src python scripts/seat_torque.py paper-1 healthy-1h --duration 250 [--json out]

Per seat (closed = 0 deg, open = 90 deg):
  * rest: mean of (sensor - twin) over the dwell on the seat, from 1 s after the stroke ended
    (the twin's torque at rest is its trapped pressure);
  * motion: mean and max |sensor - twin| while stroking within ``seat_width_deg`` of the seat
    (true angle), excluding the first stroke of each kind (the estimators start untrained).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from typing import Any

from sva.profile import Command, State
from sva.sim.actuator import Actuator
from sva.sim.scenario import load_scenario

S = State
REST_SETTLE_S = 1.0  # s after a stroke ends before the dwell counts as "at rest"


class _Acc:
    def __init__(self) -> None:
        self.n = 0
        self.sum = 0.0
        self.abs_sum = 0.0
        self.abs_max = 0.0

    def add(self, d: float) -> None:
        self.n += 1
        self.sum += d
        self.abs_sum += abs(d)
        self.abs_max = max(self.abs_max, abs(d))

    def out(self) -> dict[str, Any]:
        if not self.n:
            return {"samples": 0}
        return {"samples": self.n, "mean_nm": self.sum / self.n,
                "mean_abs_nm": self.abs_sum / self.n, "max_abs_nm": self.abs_max}


def measure(name: str, duration: float | None) -> dict[str, Any]:
    sc = load_scenario(name)
    if duration is not None:
        sc = replace(sc, duration=duration)
    a = Actuator(sc.actuator)
    cyc = sc.cycle
    assert cyc is not None, "the scenario needs a cycle"
    width = sc.actuator.plant.load.seat_width_deg
    acc = {k: _Acc() for k in ("rest_closed", "rest_open", "motion_closed", "motion_open",
                               "motion_mid")}
    strokes = {"open": 0, "close": 0}
    phase, next_t, done = "wait_open", cyc.start, 0
    faults = sorted(sc.faults, key=lambda f: f.t)
    fi = 0
    for _ in range(round(sc.duration / a.dt)):
        while fi < len(faults) and faults[fi].t <= a.t + 1e-9:
            a.inject_fault(faults[fi].sensor, faults[fi].kind, faults[fi].value)
            fi += 1
        st = a.state
        if phase == "wait_open" and a.t >= next_t - 1e-9 and not (cyc.count and done >= cyc.count):
            a.command(Command.OPEN)
            phase, strokes["open"] = "opening", strokes["open"] + 1
        elif phase == "opening" and st != S.S10_OPENING:
            phase, next_t = "wait_close", a.t + cyc.open_dwell
        elif phase == "wait_close" and a.t >= next_t - 1e-9:
            a.command(Command.CLOSE)
            phase, strokes["close"] = "closing", strokes["close"] + 1
        elif phase == "closing" and st != S.S9_CLOSING:
            phase, next_t, done = "wait_open", a.t + cyc.close_dwell, done + 1
        s, truth = a.step()
        d = s.torque_sensor - s.torque_twin
        since = s.t - a.firmware.fsm.since
        if s.state in (S.S4_CLOSED, S.S5_OPEN) and since >= REST_SETTLE_S:
            acc["rest_closed" if s.state == S.S4_CLOSED else "rest_open"].add(d)
        elif s.state in (S.S9_CLOSING, S.S10_OPENING) and min(strokes.values()) >= 2:
            zone = ("motion_closed" if truth.position < width else
                    "motion_open" if truth.position > 90.0 - width else "motion_mid")
            acc[zone].add(d)
    return {"scenario": sc.name, "duration_s": sc.duration, "seat_width_deg": width,
            "seat_factor": sc.actuator.plant.load.seat_factor,
            **{k: v.out() for k, v in acc.items()},
            "final": {"coulomb_nm": a.status.coulomb, "eta_open": a.status.eta_open,
                      "eta_close": a.status.eta_close}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="+")
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    results = [measure(n, args.duration) for n in args.scenarios]
    for r in results:
        print(f"{r['scenario']} ({r['duration_s']:.0f} s, seat_factor {r['seat_factor']}):")
        for k in ("rest_closed", "rest_open", "motion_closed", "motion_open", "motion_mid"):
            v = r[k]
            if v["samples"]:
                print(f"  {k:14s} sensor-twin mean {v['mean_nm']:8.2f} Nm, "
                      f"mean |.| {v['mean_abs_nm']:7.2f}, max |.| {v['max_abs_nm']:7.2f} "
                      f"({v['samples']} samples)")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=1)
    return 0 if all(math.isfinite(r["final"]["coulomb_nm"]) for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
