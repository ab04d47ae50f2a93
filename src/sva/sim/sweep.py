"""Monte-Carlo sweeps of scenarios: fault kinds, magnitudes, onset times, plant parameters,
seeds; in parallel, resumable, reproducible from one master seed.

Sweep file (YAML; see docs/scenarios.md)::

    name: drift
    base: paper-1               # built-in scenario, or a path relative to this file
    duration: 300               # optional: overrides the base's duration
    runs: 3                     # Monte-Carlo runs per grid point
    seed: 2026                  # master seed: run i gets SeedSequence(seed, spawn_key=(i,))
    fault:                      # the fault each run adds to the base (axes fill it in)
      sensor: position
      at: {cycle: 3, phase: rest-open}
    axes:                       # dotted paths; a list is a grid axis, a mapping is sampled
      fault.kind: [DRIFT, BIAS]
      fault.value: [0.1, 0.5]
      fault.at.offset: {uniform: [0.0, 10.0]}
      actuator.plant.pump.eta_ref: [0.877, 0.85]

Run ``i`` is grid point ``i // runs``, replicate ``i % runs``. Each finished run appends one
JSON line (keyed by ``index``) to the results file; running again skips the runs it holds.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import copy
import hashlib
import itertools
import json
import math
import os
import statistics
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from sva.config.loader import ConfigError, compose, read_file
from sva.sim.progress import Progress

SWEEP_KEYS = ("name", "base", "duration", "runs", "seed", "fault", "axes")
TIMING_FIELDS = ("wall_time_s",)


@dataclass(slots=True)
class Axis:
    path: str
    values: list[Any] | None = None  # a grid axis
    dist: tuple[str, list[Any]] | None = None  # a sampled one: ("uniform", [lo, hi]) ...


@dataclass(slots=True)
class Sweep:
    name: str
    source: str
    base: dict[str, Any]
    runs: int
    seed: int
    fault: dict[str, Any] | None
    axes: list[Axis] = field(default_factory=list)
    duration: float | None = None

    @property
    def grid(self) -> list[dict[str, Any]]:
        grid_axes = [a for a in self.axes if a.values is not None]
        combos = itertools.product(*(a.values or [] for a in grid_axes))
        return [{a.path: v for a, v in zip(grid_axes, c, strict=True)} for c in combos]

    @property
    def total(self) -> int:
        return len(self.grid) * self.runs

    @property
    def key(self) -> str:
        """Identifies the sweep's definition: a results file belongs to one sweep."""
        blob = json.dumps([self.base, self.runs, self.seed, self.fault, self.duration,
                           [(a.path, a.values, a.dist) for a in self.axes]], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ---- the sweep file -------------------------------------------------------------------------
def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file; errors name the key and the line."""
    p = Path(path)
    text = read_file(p)
    src = str(p)
    root = compose(text, src)
    if not isinstance(root, yaml.MappingNode):
        raise ConfigError("expected a mapping", source=src)

    def err(msg: str, node: yaml.Node, key: str) -> ConfigError:
        return ConfigError(msg, source=src, line=node.start_mark.line + 1, key=key)

    nodes = {k.value: (k, v) for k, v in root.value}
    for name, (k, _) in nodes.items():
        if name not in SWEEP_KEYS:
            raise err(f"unknown key (expected one of: {', '.join(SWEEP_KEYS)})", k, name)
    plain = yaml.safe_load(text)
    for req in ("base", "runs", "seed"):
        if req not in plain:
            raise err("is required", root, req)
    runs, seed = plain["runs"], plain["seed"]
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise err("must be an integer >= 1", nodes["runs"][1], "runs")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise err("must be an integer >= 0", nodes["seed"][1], "seed")
    fault = plain.get("fault")
    if fault is not None and not isinstance(fault, dict):
        raise err("expected a mapping (the fault's keys)", nodes["fault"][1], "fault")
    sweep = Sweep(name=str(plain.get("name", p.stem)), source=src,
                  base=_base(plain["base"], p, err, nodes["base"][1]), runs=runs, seed=seed,
                  fault=fault, duration=plain.get("duration"))
    if "axes" in nodes:
        sweep.axes = _axes(nodes["axes"][1], err)
    for axis in sweep.axes:
        if axis.path.startswith("fault.") and sweep.fault is None:
            raise err("a fault axis needs a fault", nodes["axes"][1], f"axes.{axis.path}")
    _check_points(sweep, nodes, err)
    return sweep


def _base(spec: Any, here: Path, err: Any, node: yaml.Node) -> dict[str, Any]:
    from sva.sim.scenario import BUILTIN

    if not isinstance(spec, str):
        raise err("expected a built-in scenario name or a path", node, "base")
    path = here.parent / spec
    if path.exists():
        text = path.read_text(encoding="utf-8")
    elif spec in BUILTIN:
        text = (resources.files("sva") / "data" / "scenarios" / f"{spec}.yaml").read_text(
            encoding="utf-8")
    else:
        raise err(f"no such file, and not a built-in scenario ({', '.join(BUILTIN)})", node,
                  "base")
    data = yaml.safe_load(text)
    if not isinstance(data, dict):
        raise err("the base scenario is not a mapping", node, "base")
    return data


def _axes(node: yaml.Node, err: Any) -> list[Axis]:
    if not isinstance(node, yaml.MappingNode):
        raise err("expected a mapping of dotted paths to values", node, "axes")
    out = []
    for k, v in node.value:
        key = f"axes.{k.value}"
        value = yaml.safe_load(yaml.serialize(v))
        if isinstance(value, list) and value:
            out.append(Axis(k.value, values=value))
        elif isinstance(value, dict) and len(value) == 1:
            (kind, args), = value.items()
            ok = (kind == "uniform" and isinstance(args, list) and len(args) == 2
                  and all(isinstance(a, (int, float)) for a in args) and args[0] <= args[1]) \
                or (kind == "choice" and isinstance(args, list) and args)
            if not ok:
                raise err("expected {uniform: [lo, hi]} or {choice: [a, b, ...]}", v, key)
            out.append(Axis(k.value, dist=(kind, args)))
        else:
            raise err("expected a non-empty list (grid) or {uniform: [lo, hi]} / "
                      "{choice: [...]} (sampled)", v, key)
    return out


def _check_points(sweep: Sweep, nodes: dict[str, Any], err: Any) -> None:
    """Every grid point must make a valid scenario (checked before any run starts)."""
    for j in range(len(sweep.grid)):
        try:
            scenario_text(sweep, j * sweep.runs)
        except ConfigError as exc:
            point = ", ".join(f"{k}={v!r}" for k, v in sweep.grid[j].items())
            where = nodes.get("axes", nodes["base"])[1]
            raise err(f"grid point {j} ({point or 'base'}) is not a valid scenario: {exc}",
                      where, "axes") from None


# ---- one run ------------------------------------------------------------------------------
def run_values(sweep: Sweep, index: int) -> tuple[dict[str, Any], dict[str, Any], int]:
    """Run ``index``'s grid values, sampled values and actuator seed (from the master seed)."""
    point = sweep.grid[index // sweep.runs]
    state = np.random.SeedSequence(sweep.seed, spawn_key=(index,)).generate_state(2)
    rng = np.random.default_rng(int(state[1]))
    sampled: dict[str, Any] = {}
    for a in sweep.axes:
        if a.dist is not None:
            kind, args = a.dist
            sampled[a.path] = float(rng.uniform(args[0], args[1])) if kind == "uniform" \
                else args[int(rng.integers(len(args)))]
    return point, sampled, int(state[0])


def _set(doc: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split(".")
    for part in parts[:-1]:
        doc = doc.setdefault(part, {})
        if not isinstance(doc, dict):
            raise ConfigError(f"{path}: {part} is not a mapping in the scenario")
    doc[parts[-1]] = value


def scenario_text(sweep: Sweep, index: int) -> str:
    """The scenario YAML of run ``index`` (validated: raises ConfigError)."""
    from sva.sim.scenario import scenario_from_text

    point, sampled, seed = run_values(sweep, index)
    doc = copy.deepcopy(sweep.base)
    fault = copy.deepcopy(sweep.fault)
    if sweep.duration is not None:
        doc["duration"] = sweep.duration
    doc["name"] = f"{sweep.name}-{index}"
    _set(doc, "actuator.seed", seed)
    for path, value in {**point, **sampled}.items():
        if path.startswith("fault."):
            _set(fault, path.removeprefix("fault."), value)  # type: ignore[arg-type]
        else:
            _set(doc, path, value)
    if fault is not None:
        doc["faults"] = [*(doc.get("faults") or []), fault]
    text = yaml.safe_dump(doc, sort_keys=False)
    scenario_from_text(text, f"<{sweep.name} run {index}>")
    return text


def run_one(task: tuple[str, int, str, bool]) -> dict[str, Any]:
    """Run one scenario (in a worker process) and keep what the summary needs."""
    from sva.sim.runner import run_scenario
    from sva.sim.scenario import scenario_from_text

    text, index, key, has_fault = task
    r = run_scenario(scenario_from_text(text, f"<run {index}>")).report
    out: dict[str, Any] = {"index": index, "sweep": key, "seed": r["seed"],
                           "duration_s": r["duration_s"],
                           "false_alarms": len(r["false_alarms"]),
                           "false_alarms_per_hour": r["false_alarms_per_hour"], "fault": None}
    if has_fault:
        f = r["faults"][-1]
        out["fault"] = {
            "sensor": f["sensor"], "kind": f["kind"], "value": f["value"],
            "failure": f["failure"], "t_injected": f["t_injected"],
            "detected": f["t_detected"] is not None, "latency_s": f["latency_s"],
            "bias_at_detection": f["bias_at_detection"],
            "worst_end_error_deg": f["after"]["max_abs_plant_target_error_deg"],
            "any_s11": f["after"]["any_s11"]}
    out["wall_time_s"] = r["wall_time_s"]
    return out


# ---- the sweep ----------------------------------------------------------------------------
def read_results(path: Path, key: str) -> dict[int, dict[str, Any]]:
    """The runs already in ``path`` (a torn last line, from an interrupted sweep, is ignored)."""
    done: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return done
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if rec.get("sweep") != key:
            raise ConfigError("holds results of a different sweep (its definition changed): "
                              "delete it or give another --out", source=str(path), line=n)
        done[rec["index"]] = rec
    return done


class _Serial(cf.Executor):
    """Runs each task at its submission, in this process (``--jobs 1``: no pool to start)."""

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> cf.Future[Any]:
        fut: cf.Future[Any] = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller through the future, as a pool does
            fut.set_exception(exc)
        return fut


@contextlib.contextmanager
def _executor(backend: str, workers: int) -> Iterator[cf.Executor]:
    if backend == "serial" or (backend == "process" and workers == 1):
        yield _Serial()
        return
    if backend == "process":
        with cf.ProcessPoolExecutor(max_workers=workers) as ex:
            yield ex
        return
    if backend != "dask":
        raise ConfigError(f"unknown backend {backend!r} (process, serial or dask)")
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("the dask backend needs dask.distributed, which is not installed "
                          "(pip install 'dask[distributed]'), or use --backend process"
                          ) from None
    address = os.environ.get("SVA_DASK_SCHEDULER")
    if address:  # a cluster's scheduler (its workers need sva-twin installed)
        with Client(address) as client:
            yield client.get_executor()
        return
    # A local cluster: scheduler and workers on loopback, no dashboard (it would listen on
    # every interface).
    with Client(n_workers=workers, threads_per_worker=1, host="127.0.0.1",
                dashboard_address=None) as client:
        yield client.get_executor()


def _as_done(ex: cf.Executor, fn: Any, tasks: list[Any]) -> Iterator[cf.Future[Any]]:
    """The futures of ``fn`` over ``tasks`` as they finish. A serial executor runs a task when
    it is submitted, so it gets them one at a time: each run is written (and the progress
    moves) before the next one starts, as with a pool."""
    if isinstance(ex, _Serial):
        return (ex.submit(fn, task) for task in tasks)
    return cf.as_completed([ex.submit(fn, task) for task in tasks])


def run_sweep(sweep: Sweep, results: Path, max_workers: int | None = None,
              backend: str = "process", progress: IO[str] | None = None
              ) -> dict[int, dict[str, Any]]:
    """Run the sweep's missing runs into ``results`` (JSONL); returns every run by index.

    Each run is seeded from the master seed and its index (:func:`run_values`), so the
    records do not depend on ``max_workers`` or on the backend; they are appended in the
    order the runs finish (a killed sweep keeps every finished run) and read back by index.
    """
    key = sweep.key
    done = read_results(results, key)
    todo = [i for i in range(sweep.total) if i not in done]
    workers = max_workers or os.cpu_count() or 1
    tasks = [(scenario_text(sweep, i), i, key, sweep.fault is not None) for i in todo]
    if not tasks:
        if progress is not None:
            progress.write(f"{sweep.name}: all {sweep.total} runs already in {results}\n")
        return done
    results.parent.mkdir(parents=True, exist_ok=True)
    # Imported here, once: forked pool workers inherit it instead of each importing the
    # simulation (scipy included) before its first run.
    import sva.sim.runner  # noqa: F401
    bar = Progress(sweep.name, len(tasks), progress, unit="runs")
    simulated = 0.0
    with _executor(backend, workers) as ex, results.open("a", encoding="utf-8") as out:
        for n, fut in enumerate(_as_done(ex, run_one, tasks), 1):
            rec = fut.result()
            out.write(json.dumps(rec) + "\n")
            out.flush()  # a killed sweep keeps every finished run
            done[rec["index"]] = rec
            simulated += rec["duration_s"]
            bar.update(n, simulated)
    bar.finish()
    return done


def throughput(runs: list[dict[str, Any]], wall: float) -> float:
    """Simulated hours per wall hour of a sweep's runs that took ``wall`` s in all."""
    return sum(r["duration_s"] for r in runs) / wall if wall > 0 else math.inf


# ---- the summary --------------------------------------------------------------------------
def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def summarise(runs: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    """Per fault kind and magnitude: detection probability, latency, false alarms, errors."""
    groups: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for rec in (runs[i] for i in sorted(runs)):
        f = rec["fault"]
        groups.setdefault((f["kind"], f["value"]) if f else ("none", 0.0), []).append(rec)
    rows = []
    for (kind, value), recs in sorted(groups.items()):
        faults = [r["fault"] for r in recs if r["fault"] and r["fault"]["t_injected"] is not None]
        lat = [f["latency_s"] for f in faults if f["latency_s"] is not None]
        errs = [f["worst_end_error_deg"] for f in faults if f["worst_end_error_deg"] is not None]
        hours = sum(r["duration_s"] for r in recs) / 3600.0
        rows.append({
            "kind": kind, "value": value, "runs": len(recs), "injected": len(faults),
            "detected": sum(f["detected"] for f in faults),
            "p_detect": sum(f["detected"] for f in faults) / len(faults) if faults else None,
            "latency_median_s": statistics.median(lat) if lat else None,
            "latency_p95_s": _pct(lat, 95.0),
            "false_alarms_per_hour": sum(r["false_alarms"] for r in recs) / hours,
            "worst_error_after_deg": max(errs, default=None),
            "runs_with_s11": sum(bool(f["any_s11"]) for f in faults)})
    return rows


def markdown(rows: list[dict[str, Any]], title: str) -> str:
    def f(x: Any, spec: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)

    lines = [f"## Sweep {title}", "",
             "| fault | magnitude | runs | injected | detected | P(detect) | latency median s "
             "| latency p95 s | false alarms / h | worst \\|error\\| after deg | runs with S11 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['kind']} | {f(r['value'], 'g')} | {r['runs']} | {r['injected']} "
                     f"| {r['detected']} | {f(r['p_detect'], '.2f')} "
                     f"| {f(r['latency_median_s'], '.3f')} | {f(r['latency_p95_s'], '.3f')} "
                     f"| {f(r['false_alarms_per_hour'], '.2f')} "
                     f"| {f(r['worst_error_after_deg'], '.2f')} | {r['runs_with_s11']} |")
    return "\n".join(lines) + "\n"


def plot_summary(rows: list[dict[str, Any]], path: Path) -> str | None:
    """Detection probability and latency per magnitude, one line per fault kind. Returns a
    note instead when matplotlib is not installed (it is an optional extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed: no summary plot (pip install matplotlib)"
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for kind in sorted({r["kind"] for r in rows}):
        mine = [r for r in rows if r["kind"] == kind]
        x = [r["value"] for r in mine]
        ax1.plot(x, [r["p_detect"] if r["p_detect"] is not None else math.nan for r in mine],
                 "o-", label=kind)
        med = [r["latency_median_s"] if r["latency_median_s"] is not None else math.nan
               for r in mine]
        p95 = [r["latency_p95_s"] if r["latency_p95_s"] is not None else math.nan
               for r in mine]
        ax2.plot(x, med, "o-", label=f"{kind} median")
        ax2.plot(x, p95, "x--", label=f"{kind} p95")
    ax1.set_xlabel("fault magnitude")
    ax1.set_ylabel("P(detect)")
    ax1.set_ylim(-0.05, 1.05)
    ax1.legend()
    ax2.set_xlabel("fault magnitude")
    ax2.set_ylabel("detection latency, s")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return None


def main_sweep(file: str, out: str | None, max_workers: int | None, backend: str,
               plot: bool = True, quiet: bool = False) -> int:
    """``svasim sweep``: run, then the table on stdout and in ``<out>.md`` (+ ``<out>.png``)."""
    sweep = load_sweep(file)
    prefix = Path(out) if out else Path(Path(file).stem)
    results = prefix.with_suffix(".jsonl")
    runs = run_sweep(sweep, results, max_workers, backend,
                     progress=None if quiet else sys.stderr)
    table = markdown(summarise(runs), sweep.name)
    prefix.with_suffix(".md").write_text(table, encoding="utf-8")
    sys.stdout.write(table)
    print(f"results: {results}, table: {prefix.with_suffix('.md')}")
    if plot:
        note = plot_summary(summarise(runs), prefix.with_suffix(".png"))
        print(note or f"plot: {prefix.with_suffix('.png')}")
    return 0
