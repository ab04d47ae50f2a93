#!/usr/bin/env python3
"""Break a sweep's results down by one of its axes (default: the fault's phase) and magnitude.

    .venv/bin/python scripts/sweep_by_phase.py examples/sweep-issue11.yaml \\
        docs/sweeps/issue11.jsonl [--axis fault.at.phase]

Per group: runs, detected, the largest and the 95th-percentile |bias at detection| (reading
minus truth when the sensor was declared faulty), the median latency, the worst true end error
of the strokes after the fault, runs with a stroke ending in S11, false alarms.
"""

from __future__ import annotations

import argparse
import json
import statistics
from typing import Any

import numpy as np

from sva.sim.sweep import load_sweep, run_values


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep")
    p.add_argument("results")
    p.add_argument("--axis", default="fault.at.phase")
    args = p.parse_args()
    sweep = load_sweep(args.sweep)
    groups: dict[tuple[Any, Any], list[dict[str, Any]]] = {}
    with open(args.results, encoding="utf-8") as fp:
        for line in fp:
            rec = json.loads(line)
            values, _, _ = run_values(sweep, rec["index"])
            groups.setdefault((values.get(args.axis), values.get("fault.value")), []).append(rec)
    print(f"| {args.axis} | magnitude | runs | detected | max \\|bias\\| at detection "
          "| p95 \\|bias\\| | latency median s | worst end error after (deg) | S11 | "
          "false alarms |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for (axis, value), recs in sorted(groups.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        faults = [r["fault"] for r in recs if r["fault"]]
        det = [f for f in faults if f["detected"]]
        bias = [abs(f["bias_at_detection"]) for f in det if f["bias_at_detection"] is not None]
        lat = [f["latency_s"] for f in det]
        errs = [f["worst_end_error_deg"] for f in faults if f["worst_end_error_deg"] is not None]
        print(f"| {axis} | {value:g} | {len(recs)} | {len(det)} "
              f"| {max(bias, default=float('nan')):.2f} "
              f"| {float(np.percentile(bias, 95)) if bias else float('nan'):.2f} "
              f"| {statistics.median(lat) if lat else float('nan'):.2f} "
              f"| {max(errs, default=float('nan')):.2f} | {sum(f['any_s11'] for f in faults)} "
              f"| {sum(r['false_alarms'] for r in recs)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
