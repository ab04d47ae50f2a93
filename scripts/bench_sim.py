#!/usr/bin/env python3
"""Benchmark: how much faster than real time svasim runs, and a sweep's throughput.

    .venv/bin/python scripts/bench_sim.py [--base DIR] [--mypyc] [--installed PYTHON]
                                          [--repeat 3] [--rounds 2] [--no-sweep]
                                          [paper-1 healthy-1h ...]

Every figure is measured in this one run, side by side:

* per scenario, the real-time factor (simulated s / wall s of ``run_scenario``, median of
  ``--repeat`` runs in one process) and its CPU time, in a child process per tree and round,
  the trees alternating (this tree, and ``--base``: another checkout, e.g. a worktree of the
  commit before a change, ``git worktree add /work/wt/simbase main``); also the first
  actuator's construction in a fresh process (the detector design it computes once);
* a small sweep (``--sweep-runs`` runs of ``--sweep-duration`` s of paper-1) with
  ``--jobs`` 1 and 2: simulated hours per wall hour, pool start and every run included
  (the simulation's modules imported before the clock starts);
* with ``--mypyc``, a third tree: a copy of this one in a temporary directory whose per-period
  modules (:data:`MYPYC_MODULES`, the same source) are compiled to C extensions by mypyc (it
  comes with mypy; it needs a C compiler), removed at the end;
* with ``--installed PYTHON``, the ``sva`` installed in PYTHON's environment (e.g. the compiled
  build of ``scripts/build_fast.sh``, ``.venv-fast/bin/python``), run from an empty directory.
  Its sources must be this tree's (checked first: a build of older sources is refused, its
  figures would be another code's).

On a loaded machine the absolute figures are noisy: read the ratios of the same round.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import _benchutil
import tomllib

HERE = Path(__file__).resolve().parent.parent

#: What runs every control period (plant, sensors, firmware, twin, detectors, run loop): the
#: modules ``--mypyc`` compiles, the compiled build's (pyproject.toml ``[tool.sva]``, the one
#: list). The rest (configuration, estimators' filterpy calls, report building) stays
#: interpreted.
MYPYC_MODULES = tuple(tomllib.loads((HERE / "pyproject.toml").read_text(encoding="utf-8"))
                      ["tool"]["sva"]["mypyc-modules"])

#: Run by an installed environment's python: where its ``sva`` package is, and whether the
#: per-period modules are compiled (an extension module's file is not a .py).
WHERE = r"""
import importlib, json, sys
from pathlib import Path
import sva
mods = [m[:-3].replace("/", ".") for m in sys.argv[1:]]
print(json.dumps({"package": str(Path(sva.__file__).parent),
                  "compiled": [m for m in mods
                               if not importlib.import_module(m).__file__.endswith(".py")]}))
"""

#: Run in a child with PYTHONPATH=<tree>/src: the same code measures either tree.
CHILD = r"""
import json, statistics, sys, time
from sva.sim.runner import run_scenario
from sva.sim.scenario import load_scenario
from sva.sim.actuator import Actuator
name, repeat = sys.argv[1], int(sys.argv[2])
sc = load_scenario(name)
t0 = time.perf_counter()
Actuator(sc.actuator)  # the first in this process: designs the detectors
setup = time.perf_counter() - t0
walls, cpus = [], []
for _ in range(repeat):
    c0, w0 = time.process_time(), time.perf_counter()
    run_scenario(sc)
    walls.append(time.perf_counter() - w0)
    cpus.append(time.process_time() - c0)
print(json.dumps({"setup_s": setup, "wall_s": statistics.median(walls),
                  "cpu_s": statistics.median(cpus), "walls": walls,
                  "duration_s": sc.duration,
                  "steps": round(sc.duration / sc.actuator.controller.period)}))
"""

SWEEP = """name: bench
base: paper-1
duration: {duration}
runs: {runs}
seed: 11
"""

#: The sweep in a child: this tree, jobs 1 and 2 (fresh results files: everything runs).
SWEEP_CHILD = r"""
import json, sys, time
from pathlib import Path
from sva.sim.sweep import load_sweep, run_sweep, throughput
import sva.sim.runner  # imported before the clock starts, for either number of jobs
sweep = load_sweep(sys.argv[1])
out = {}
for jobs in map(int, sys.argv[3:]):
    results = Path(sys.argv[2]) / f"jobs{jobs}.jsonl"
    t0 = time.perf_counter()
    runs = run_sweep(sweep, results, max_workers=jobs)
    wall = time.perf_counter() - t0
    out[jobs] = {"wall_s": wall, "runs": len(runs),
                 "sim_h_per_wall_h": throughput(list(runs.values()), wall)}
print(json.dumps(out))
"""


#: A tree (its src/ on PYTHONPATH, this interpreter) or an installed environment's python.
Tree = Path | tuple[str, str]


def _child(tree: Tree, code: str, *args: str) -> dict[str, Any]:
    if isinstance(tree, Path):
        python, cwd = sys.executable, None
        env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    else:  # an installed package, run from an empty directory: nothing found by walking up
        python, cwd = tree
        env = _benchutil.installed_env()
    out = subprocess.run([python, "-c", code, *args], env=env, check=True, cwd=cwd,
                         capture_output=True, text=True, timeout=3600)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def stale_files(package: Path, src: Path = HERE / "src" / "sva") -> list[str]:
    """The files of the ``sva`` package ``src`` that an installed copy at ``package`` lacks or
    holds in another version (an installed build of older sources: rebuild it)."""
    return sorted(str(f.relative_to(src)) for f in src.rglob("*")
                  if f.is_file() and "__pycache__" not in f.parts
                  and (not (package / f.relative_to(src)).is_file()
                       or (package / f.relative_to(src)).read_bytes() != f.read_bytes()))


def installed(python: str, cwd: str) -> tuple[str, str]:
    """``python``'s installed ``sva``, checked: the same sources as this tree's, and compiled
    (the per-period modules are extensions); exits with the reason otherwise."""
    python = os.path.abspath(python)  # not resolved: a venv's python is a symlink
    where = _child((python, cwd), WHERE, *MYPYC_MODULES)
    if stale := stale_files(Path(where["package"])):
        sys.exit(f"bench_sim: {python}'s sva ({where['package']}) is not this tree's sources "
                 f"({len(stale)} files differ, e.g. {stale[0]}): rebuild it with "
                 "scripts/build_fast.sh")
    print(f"installed: {where['package']}, {len(where['compiled'])} of {len(MYPYC_MODULES)} "
          "per-period modules compiled", file=sys.stderr)
    return python, cwd


def build_mypyc(tmp: Path) -> Path:
    """A copy of this tree's src/ under ``tmp`` with :data:`MYPYC_MODULES` compiled in place;
    returns the tree (``tmp``, holding ``src``). Takes a minute or two."""
    src = tmp / "src"
    shutil.copytree(HERE / "src", src, ignore=shutil.ignore_patterns("__pycache__"))
    # The project's mypy settings that matter here (pyproject.toml: untyped scipy, filterpy).
    (src / "mypy.ini").write_text("[mypy]\nignore_missing_imports = True\n", encoding="utf-8")
    subprocess.run([sys.executable, "-m", "mypyc", *MYPYC_MODULES], cwd=src, check=True,
                   capture_output=True, text=True, timeout=1800)
    return tmp


def bench_runs(trees: dict[str, Tree], names: list[str], repeat: int, rounds: int
               ) -> list[dict[str, Any]]:
    rows = []
    for name in names:
        for rnd in range(1, rounds + 1):
            for label, tree in trees.items():
                r = _child(tree, CHILD, name, str(repeat))
                rows.append({"scenario": name, "tree": label, "round": rnd, **r,
                             "rtf_wall": r["duration_s"] / r["wall_s"],
                             "rtf_cpu": r["duration_s"] / r["cpu_s"],
                             "us_per_step": 1e6 * r["wall_s"] / r["steps"],
                             "cpu_us_per_step": 1e6 * r["cpu_s"] / r["steps"]})
    return rows


def bench_sweep(runs: int, duration: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "bench.yaml"
        f.write_text(SWEEP.format(duration=duration, runs=runs), encoding="utf-8")
        out = _child(HERE, SWEEP_CHILD, str(f), tmp, "1", "2")
    return {"runs": runs, "duration_s": duration, "jobs": out}


def _print(rows: list[dict[str, Any]], sweep: dict[str, Any] | None, repeat: int) -> None:
    print(f"python {sys.version.split()[0]} on {platform.machine()}, {os.cpu_count()} cores; "
          f"median of {repeat} runs per process")
    print(f"{'scenario':12s} {'tree':6s} {'round':>5s} {'wall s':>7s} {'cpu s':>7s} "
          f"{'x real time':>11s} {'x (cpu)':>8s} {'us/period':>9s} {'cpu us':>7s} "
          f"{'setup s':>8s}")
    for r in rows:
        print(f"{r['scenario']:12s} {r['tree']:6s} {r['round']:5d} {r['wall_s']:7.2f} "
              f"{r['cpu_s']:7.2f} {r['rtf_wall']:11.0f} {r['rtf_cpu']:8.0f} "
              f"{r['us_per_step']:9.1f} {r['cpu_us_per_step']:7.1f} {r['setup_s']:8.2f}")
    trees = {r["tree"] for r in rows}
    # (numerator tree, denominator tree): CPU time ratios, same scenario and round
    for slow, fast in (("base", "this"), ("this", "mypyc"), ("this", "venv")):
        if slow not in trees or fast not in trees:
            continue
        print(f"speed-up ({slow} cpu / {fast} cpu, same round):")
        for name in dict.fromkeys(r["scenario"] for r in rows):
            ratios = []
            for rnd in sorted({r["round"] for r in rows}):
                by = {r["tree"]: r for r in rows if r["scenario"] == name and r["round"] == rnd}
                ratios.append(by[slow]["cpu_s"] / by[fast]["cpu_s"])
            print(f"  {name:12s} " + "  ".join(f"{x:.2f}x" for x in ratios)
                  + f"  (median {statistics.median(ratios):.2f}x)")
    if sweep:
        print(f"sweep: {sweep['runs']} runs of {sweep['duration_s']:.0f} s (paper-1), "
              "simulated hours per wall hour:")
        for jobs, s in sweep["jobs"].items():
            print(f"  --jobs {jobs}: {s['wall_s']:6.2f} s wall  {s['sim_h_per_wall_h']:7.0f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenarios", nargs="*", default=["paper-1", "healthy-1h"])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--base", type=Path, help="another checkout to measure alongside")
    p.add_argument("--no-sweep", action="store_true")
    p.add_argument("--mypyc", action="store_true",
                   help="also measure a copy of this tree with the per-period modules "
                        "compiled by mypyc (in a temporary directory)")
    p.add_argument("--installed", metavar="PYTHON",
                   help="also measure the sva installed for PYTHON (e.g. the compiled build's "
                        ".venv-fast/bin/python), if it is this tree's sources")
    p.add_argument("--sweep-runs", type=int, default=8)
    p.add_argument("--sweep-duration", type=float, default=60.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    trees: dict[str, Tree] = {"this": HERE}
    if args.base is not None:
        if not (args.base / "src" / "sva").is_dir():
            p.error(f"--base {args.base}: no src/sva there")
        trees = {"base": args.base.resolve(), "this": HERE}
    with tempfile.TemporaryDirectory() as tmp:
        if args.mypyc:
            trees["mypyc"] = build_mypyc(Path(tmp) / "mypyc")
        if args.installed:
            (Path(tmp) / "run").mkdir()
            trees["venv"] = installed(args.installed, str(Path(tmp) / "run"))
        rows = bench_runs(trees, args.scenarios, args.repeat, args.rounds)
    sweep = None if args.no_sweep else bench_sweep(args.sweep_runs, args.sweep_duration)
    if args.json:
        print(json.dumps({"python": sys.version.split()[0], "machine": platform.machine(),
                          "cores": os.cpu_count(), "runs": rows, "sweep": sweep}, indent=2))
        return 0
    _print(rows, sweep, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
