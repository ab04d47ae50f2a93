#!/usr/bin/env python3
"""Benchmark: how much faster than real time the actuator loop runs (svasim, no bus).

    .venv/bin/python scripts/bench_sim.py [--repeat 3] [paper-1 paper-2 ...]

Reports, per scenario, the wall time and the process CPU time of each run and the real-time
factor (simulated seconds / wall seconds), median over the repeats, all measured in this run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

from sva.sim.runner import run_scenario
from sva.sim.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenarios", nargs="*", default=["paper-1", "paper-2"])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    results = []
    for name in args.scenarios:
        sc = load_scenario(name)
        walls, cpus = [], []
        for _ in range(args.repeat):
            c0, w0 = time.process_time(), time.perf_counter()
            run_scenario(sc)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        steps = round(sc.duration / sc.actuator.controller.period)
        w, c = statistics.median(walls), statistics.median(cpus)
        results.append({"scenario": name, "simulated_s": sc.duration, "steps": steps,
                        "wall_s": w, "cpu_s": c, "rtf_wall": sc.duration / w,
                        "rtf_cpu": sc.duration / c, "us_per_step": 1e6 * w / steps,
                        "walls": walls})
    if args.json:
        print(json.dumps({"python": sys.version.split()[0], "machine": platform.machine(),
                          "results": results}, indent=2))
        return 0
    print(f"python {sys.version.split()[0]} on {platform.machine()}, median of {args.repeat}")
    print(f"{'scenario':12s} {'sim s':>7s} {'wall s':>7s} {'cpu s':>7s} {'x real time':>12s}"
          f" {'us/period':>10s}")
    for r in results:
        print(f"{r['scenario']:12s} {r['simulated_s']:7.0f} {r['wall_s']:7.2f} {r['cpu_s']:7.2f}"
              f" {r['rtf_wall']:12.0f} {r['us_per_step']:10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
