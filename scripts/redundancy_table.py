#!/usr/bin/env python3
"""Run the built-in fault scenarios of issue 11 and print their figures as a Markdown table.

    .venv/bin/python scripts/redundancy_table.py [--workers 2] [--out docs/redundancy-table.md]

Per scenario and fault: detection latency, the sensor's bias at detection (reading - truth),
false alarms, the worst true end error of the strokes after the fault (plant vs target),
whether any stroke after it ended in S11, and the estimators' tracking error (efficiency
estimate vs the plant's true effective efficiency) from the second stroke of each kind.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
from pathlib import Path
from typing import Any

SCENARIOS = ("drift-rest", "drift-motion", "bias-step", "noise-burst", "torque-stuck",
             "pump-wear", "sudden-leak", "paper-1", "paper-2", "healthy-1h")


def run(name: str) -> dict[str, Any]:
    from sva.sim.runner import run_scenario
    from sva.sim.scenario import load_scenario

    return run_scenario(load_scenario(name)).report


def eta_error_from_second(report: dict[str, Any]) -> float | None:
    """Worst |estimate - truth| / truth (%) over the strokes after the first of each kind."""
    worst: float | None = None
    for kind in ("open", "close"):
        errs = [abs(s["eta_error_pct"]) for s in report["strokes"]
                if s["kind"] == kind and s.get("eta_error_pct") is not None][1:]
        if errs:
            worst = max(errs) if worst is None else max(worst, max(errs))
    return worst


def rows(name: str, r: dict[str, Any]) -> list[str]:
    def f(x: Any, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    eta = eta_error_from_second(r)
    fa = len(r["false_alarms"])
    out = []
    for flt in r["faults"] or [None]:
        if flt is None:
            out.append(f"| {name} | - | - | - | {fa} | - | - | {f(eta, '.2f')} |")
            continue
        after = flt["after"]
        detectors = ",".join(flt["detectors"]) or "-"
        out.append(
            f"| {name} | {flt['sensor']} {flt['kind']} {flt['value']:g} "
            f"| {f(flt['latency_s'], '.2f')} s ({detectors}) "
            f"| {f(flt['bias_at_detection'], '.2f')} | {fa} "
            f"| {f(after['max_abs_plant_target_error_deg'], '.2f')} "
            f"| {'yes' if after['any_s11'] else 'no'} | {f(eta, '.2f')} |")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    with cf.ProcessPoolExecutor(args.workers) as pool:
        reports = dict(zip(SCENARIOS, pool.map(run, SCENARIOS), strict=True))
    lines = ["| scenario | fault | detected after | bias at detection | false alarms "
             "| worst end error after (deg) | S11 after | eta error from 2nd stroke (%) |",
             "|---|---|---|---:|---:|---:|---|---:|"]
    for name in SCENARIOS:
        lines += rows(name, reports[name])
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
