"""``svasim``: run an actuator scenario faster than real time, with no bus.

    svasim run paper-1 --report report.json --plot out.png
    svasim run my-scenario.yaml --config actuator.yaml
    svasim run healthy-1h --json > report.json   # progress on stderr, report on stdout
    svasim list
    svasim config            # the default configuration as YAML, every key (no units: they are
                             # the comments beside the fields in sva/config/schema.py)
    svasim validate FILE     # check a scenario, --config or sweep file without running it
    svasim sweep examples/sweep-drift.yaml --out results/drift --jobs 2   # Monte-Carlo sweep
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from sva.cli.common import (
    add_logging_arguments,
    add_version_argument,
    configure_logging,
    pipe_safe,
)
from sva.config.loader import ConfigError, to_plain
from sva.config.schema import ActuatorConfig
from sva.sim.progress import Progress
from sva.sim.scenario import BUILTIN, load_config, load_scenario


def _summary(report: dict[str, Any]) -> str:
    lines = [f"scenario {report['scenario']}: {report['duration_s']:.0f} s simulated in "
             f"{report['wall_time_s']:.2f} s wall = {report['real_time_factor']:.0f}x real time"]
    for c in report["cycles"]:
        o, cl, tq = c["open"], c["close"], c["torque"]
        parts = [f"cycle {c['index']}: max |plant-twin| {c['max_angle_diff_deg']:.2f} deg"]
        if o:
            parts.append(f"open eos {o['eos_diff_pct_of_stroke']:.3f} % eta {o['eta_estimate']:.4f}"
                         f"/{o['eta_true_rated']:.4f}")
        if cl:
            parts.append(f"close eos {cl['eos_diff_pct_of_stroke']:.3f} % eta "
                         f"{cl['eta_estimate']:.4f}/{cl['eta_true_rated']:.4f}")
        if tq["mean_abs_diff_nm"] is not None:
            parts.append(f"torque diff {tq['mean_abs_diff_nm']:.2f} Nm")
        lines.append("  " + ", ".join(parts))
    for f in report["faults"]:
        lat = "not detected" if f["latency_s"] is None else \
            f"detected after {1000 * f['latency_s']:.0f} ms by {'+'.join(f['detectors'])}"
        lines.append(f"  fault {f['sensor']} {f['kind']} at {f['t_injected']:.2f} s: {lat}")
    aff = report["after_first_fault"]
    if aff["strokes"]:
        lines.append(f"  after the fault: {aff['strokes']} strokes, max |plant - target| "
                     f"{aff['max_abs_plant_target_error_deg']:.2f} deg, all completed: "
                     f"{aff['all_completed']}")
    lines.append(f"  false alarms: {len(report['false_alarms'])}")
    for r in report.get("refusals", []):
        lines.append(f"  refused {r['command']} at {r['t']:.2f} s: {r['refusal']}")
    fin = report["final"]
    lines.append(f"  final: eta open {fin['eta_open']:.4f} (var {fin['eta_open_var']:.1e}), "
                 f"eta close {fin['eta_close']:.4f} (var {fin['eta_close_var']:.1e}), "
                 f"Coulomb {fin['coulomb_nm']:.1f} Nm (var {fin['coulomb_var']:.2f})")
    return "\n".join(lines)


def _cmd_run(args: argparse.Namespace) -> int:
    from sva.sim.runner import run_scenario

    if args.plot:  # matplotlib is an optional extra: say so before the run, not after it
        from sva.sim.plot import PlotUnavailable, require_matplotlib

        try:
            require_matplotlib()
        except PlotUnavailable as exc:
            print(f"svasim: error: --plot: {exc}", file=sys.stderr)
            return 1
    base = load_config(args.config) if args.config else None
    scenario = load_scenario(args.scenario, base)
    if args.seed is not None:
        import dataclasses

        scenario = dataclasses.replace(
            scenario, actuator=dataclasses.replace(scenario.actuator, seed=args.seed))
    progress = Progress(scenario.name, scenario.duration, None if args.quiet else sys.stderr)
    result = run_scenario(scenario, progress.update)
    progress.update(scenario.duration)
    progress.finish()
    if args.json:
        sys.stdout.write(json.dumps(result.report, indent=2) + "\n")
    if args.report:
        Path(args.report).write_text(json.dumps(result.report, indent=2) + "\n",
                                     encoding="utf-8")
    if args.plot:
        from sva.sim.plot import plot_run

        plot_run(result.trace, result.report, args.plot)
    if not args.quiet and not args.json:
        print(_summary(result.report))
    return 0


def _cmd_list(_: argparse.Namespace) -> int:
    for name in BUILTIN:
        sc = load_scenario(name)
        # cut at a word boundary, with a visible mark (the files hold the whole text)
        text = textwrap.shorten(sc.description, width=90, placeholder=" ...")
        print(f"{name:12s} {sc.duration:7.0f} s  {text}")
    return 0


def _cmd_config(_: argparse.Namespace) -> int:
    sys.stdout.write(yaml.safe_dump(to_plain(ActuatorConfig()), sort_keys=False))
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from sva.cli.filekinds import validate_file

    kind = validate_file(args.file, args.kind)
    print(f"{args.file}: valid {kind.noun}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from sva.sim.sweep import main_sweep

    return main_sweep(args.file, args.out, args.jobs, args.backend, plot=not args.no_plot,
                      quiet=args.quiet)


def _jobs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, not {n}")
    return n


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svasim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version_argument(parser)
    add_logging_arguments(parser)
    sub = parser.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run a scenario")
    run.add_argument("scenario", help=f"scenario file, or built-in: {', '.join(BUILTIN)}")
    run.add_argument("--report", metavar="FILE", help="write the JSON report here")
    run.add_argument("--plot", metavar="FILE", help="write the figure (PNG) here")
    run.add_argument("--config", metavar="FILE", help="actuator configuration YAML")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--json", action="store_true",
                     help="the JSON report on stdout instead of the summary")
    run.add_argument("--quiet", action="store_true",
                     help="no summary on stdout, no progress on stderr")
    run.set_defaults(func=_cmd_run)
    sub.add_parser("list", help="list built-in scenarios").set_defaults(func=_cmd_list)
    sub.add_parser("config", help="print the default configuration").set_defaults(
        func=_cmd_config)
    val = sub.add_parser("validate", help="check a scenario, actuator configuration or sweep file")
    val.add_argument("file")
    val.add_argument("--kind", choices=("scenario", "actuator", "sweep"),
                     help="what the file is (default: the kind its keys show, else scenario)")
    val.set_defaults(func=_cmd_validate)
    sw = sub.add_parser("sweep", help="Monte-Carlo sweep of a scenario (parallel, resumable)")
    sw.add_argument("file", help="sweep file (YAML: base, runs, seed, fault, axes)")
    sw.add_argument("--out", metavar="PREFIX",
                    help="results PREFIX.jsonl, table PREFIX.md, plot PREFIX.png "
                         "(default: the sweep file's name, here)")
    sw.add_argument("-j", "--jobs", "--workers", dest="jobs", type=_jobs, metavar="N",
                    help="runs at once, one process each (default: every core, "
                         f"{os.cpu_count() or 1} here); results do not depend on it")
    sw.add_argument("--backend", choices=("process", "serial", "dask"), default="process",
                    help="process pool (default), serial (in this process) or "
                         "dask.distributed (if installed; SVA_DASK_SCHEDULER)")
    sw.add_argument("--no-plot", action="store_true", help="no summary plot")
    sw.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sw.set_defaults(func=_cmd_sweep)
    return parser


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"svasim: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        raise  # stdout closed by the reader (svasim list | head -1): pipe_safe ends quietly
    except OSError as exc:
        print(f"svasim: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
