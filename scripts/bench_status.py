"""How long ``svamaster status`` takes against a node on the hub, and how many SDO requests
it makes, side by side for several variants in one run (ratios; absolute figures on a loaded
machine are noisy).

    PYTHONPATH=src python scripts/bench_status.py --runs 15
    PYTHONPATH=src python scripts/bench_status.py --runs 15 --old-src /work/main/src

Starts ``svahub --port 0`` and ``svanode --node-id 0x20 --params none`` as processes, then,
``--runs`` times and interleaved (run i of every variant before run i+1 of any), runs
``svamaster status`` in two ways for each variant:

* in-process: in one long-lived child interpreter that imports ``sva.cli.svamaster`` once
  and calls ``main()`` per run (the time of the command itself: bus, EDS, SDO, TPDOs);
* as a process (what the installed ``svamaster status`` script does: import
  ``sva.cli.svamaster``, ``main()``, exit): what a person waits for, with the interpreter
  start, the imports and the exit, each phase timed too; also its CPU time (user + system,
  from ``getrusage``), which other jobs on a loaded machine disturb less than the wall time.

Variants: ``status`` (2 SDO reads; TPDO1, 100 ms event timer, waited for up to 100 ms from
when the master starts listening; TPDO2 and TPDO3, 1 s at rest, asked for at once by a
remote request; the objects of a TPDO that answered neither within 100 ms are read by SDO),
``status --pdo-window 0`` (every TPDO asked for at once: 3 remote requests),
``status --pdo-window 1.1`` (waits for the 1 s event timers of TPDO2 and TPDO3 instead),
``status --estimates`` (the twin's estimates too: 9 reads more) and, with ``--old-src``
(default ``/work/main/src`` when it exists), ``status`` of that source tree: the code before
this change, measured by the same harness.

Then (unless ``--no-stroke``) ``monitor --json`` of each source tree, started together as
processes, over the same stroke (``svamaster open``): the time to the first row, and how far
the reported position and the twin position of a row are apart while the valve moves (the
same sample: a few hundredths of a degree; a twin up to 200 ms old: a degree or two).

The node has no SDO counter of its own (sva.node.DeviceStats counts none), so the SDO
requests are counted on the bus: a listener on the hub counts the frames to the node's SDO
server (COB-ID 0x600 + node-ID) during each run; an expedited upload is one request.
The children get a bytecode cache (PYTHONPYCACHEPREFIX in a temporary directory, warmed by
one untimed run) as an installed package has; each run starts at a random point of TPDO1's
100 ms period (seeded; see :func:`_random_phase`); ``--no-bytecode-cache`` keeps the
environment's setting (PYTHONDONTWRITEBYTECODE=1 here: every run compiles the sources).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import _benchutil

NODE_ID = 0x20
SRC = str(Path(__file__).resolve().parents[1] / "src")
DEFAULT_OLD_SRC = "/work/main/src"
SDO_RX = 0x600 + NODE_ID


@dataclass
class Variant:
    label: str
    src: str
    args: list[str]
    in_process: list[float] = field(default_factory=list)
    in_process_sdo: list[int] = field(default_factory=list)
    process: list[float] = field(default_factory=list)
    process_sdo: list[int] = field(default_factory=list)
    process_cpu: list[float] = field(default_factory=list)  # user + system time of the child
    phases: list[tuple[float, ...]] = field(default_factory=list)  # see _PHASES
    remote: int = 0  # remote requests over all its runs
    child: subprocess.Popen[str] | None = None


class SdoCounter:
    """Counts the SDO requests to the node (a python-can listener on the hub), and the
    remote requests (RTR) the status sends for the TPDOs it has not seen."""

    def __init__(self) -> None:
        self.count = 0
        self.remote = 0
        self.lock = threading.Lock()

    def __call__(self, msg: object) -> None:
        if getattr(msg, "is_remote_frame", False):
            with self.lock:
                self.remote += 1
        elif getattr(msg, "arbitration_id", None) == SDO_RX:
            with self.lock:
                self.count += 1

    def take_remote(self) -> int:
        with self.lock:
            remote, self.remote = self.remote, 0
        return remote

    def take(self) -> int:
        with self.lock:
            count, self.count = self.count, 0
        return count


def _wait_line(proc: subprocess.Popen[str], text: str, timeout: float) -> str:
    """The first output line of ``proc`` that starts with ``text`` (bounded by ``timeout``)."""
    found: list[str] = []
    done = threading.Event()

    def read() -> None:  # reads on to the end: a full pipe would block the process
        assert proc.stdout is not None
        for line in proc.stdout:
            if not found and line.startswith(text):
                found.append(line.strip())
                done.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    if not done.wait(timeout) or not found:
        raise SystemExit(f"no {text!r} from {proc.args!r} within {timeout:g} s")
    return found[0]


@contextlib.contextmanager
def _process(args: list[str], env: dict[str, str]) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen([sys.executable, *args], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        # the output is read by _wait_line's thread: waited for, not drained here
        _benchutil.stop([proc], 30, _benchutil.close_stdin, _benchutil.terminate, drain=False)


def _quiet_count(counter: SdoCounter) -> int:
    """Wait until no SDO request came for 0.3 s (every frame of the run delivered to the
    counter), then take the count."""
    quiet = threading.Event()
    while True:
        before = counter.count
        quiet.wait(0.3)
        if counter.count == before:
            return counter.take()


def _env(src: str, cache: str | None) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=src, PYTHONUNBUFFERED="1")
    env.pop("SVA_BUS", None)
    if cache is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = os.path.join(cache, str(abs(hash(src))))
    return env


# -- the in-process harness (a child interpreter) ---------------------------------------------
def child_main(url: str, args: list[str]) -> None:
    """One line per run on stdout (``ms <elapsed>``), a run per line read from stdin."""
    from sva.cli import svamaster

    for _ in sys.stdin:
        out = io.StringIO()
        start = time.perf_counter()
        with contextlib.redirect_stdout(out):
            code = svamaster.main([*args, "--bus", url])
        elapsed = time.perf_counter() - start
        if code != 0 or not out.getvalue().startswith(f"node 0x{NODE_ID:02X}"):
            print(f"failed {code} {out.getvalue()!r}", flush=True)
        else:
            print(f"ms {elapsed * 1000:.3f}", flush=True)


def _in_process_run(variant: Variant) -> float:
    child = variant.child
    assert child is not None and child.stdin is not None and child.stdout is not None
    child.stdin.write("run\n")
    child.stdin.flush()
    for line in child.stdout:  # log lines (stderr goes there too) are skipped
        if line.startswith("ms "):
            return float(line.split()[1]) / 1000
        if line.startswith("failed "):
            break
    raise SystemExit(f"{variant.label}: in-process run failed: {line!r}")


def _cpu_of_children() -> float:
    """CPU time (user + system) of the children waited for so far: the hub, the node and the
    in-process children run on to the end, so a difference is the process run between."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


#: The process run: what the installed ``svamaster`` script does (import, ``main()``, exit
#: with its status), with the time (``time.perf_counter``: CLOCK_MONOTONIC, one clock for
#: every process here) after the interpreter started, after the imports and after main().
_PHASES = ("import sys, time\n"
           "t0 = time.perf_counter()\n"
           "from sva.cli.svamaster import main\n"
           "t1 = time.perf_counter()\n"
           "code = main(sys.argv[1:])\n"
           "print(f'phases {t0} {t1} {time.perf_counter()}', file=sys.stderr)\n"
           "sys.exit(code)\n")
PHASE_NAMES = ("start", "imports", "command", "exit")


def _process_run(variant: Variant, url: str, env: dict[str, str]) -> float:
    start, cpu = time.perf_counter(), _cpu_of_children()
    proc = subprocess.run([sys.executable, "-c", _PHASES, *variant.args, "--bus", url],
                          env=env, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    end = time.perf_counter()
    variant.process_cpu.append(_cpu_of_children() - cpu)
    if proc.returncode != 0:
        raise SystemExit(f"{variant.label} failed ({proc.returncode}): {proc.stderr}")
    marks = [line.split()[1:] for line in proc.stderr.splitlines()
             if line.startswith("phases ")][-1]
    t0, t1, t2 = (float(mark) for mark in marks)
    variant.phases.append((t0 - start, t1 - t0, t2 - t1, end - t2))
    return end - start


def _variants(old_src: str | None) -> list[Variant]:
    variants = [Variant("status", SRC, ["status"]),
                Variant("status --pdo-window 0", SRC, ["status", "--pdo-window", "0"]),
                Variant("status --pdo-window 1.1", SRC, ["status", "--pdo-window", "1.1"]),
                Variant("status --estimates", SRC, ["status", "--estimates"])]
    if old_src:
        variants.append(Variant(f"old status ({old_src})", old_src, ["status"]))
    return variants


def _random_phase(rng: random.Random) -> None:
    """Start the next run at a random point of TPDO1's 100 ms period, as a person does: a run
    ends just after the last TPDO it waited for and the count after it waits for 0.3 s of
    quiet, so runs back to back would start in step with the node's event timers, and the
    wait for TPDO1 would be the same in every run (all short or all long)."""
    time.sleep(rng.uniform(0.0, 0.1))  # a benchmark's pacing, not a synchronisation


def _bench(url: str, variants: list[Variant], counter: SdoCounter, runs: int,
           cache: str | None) -> None:
    envs = {v.label: _env(v.src, cache) for v in variants}
    with contextlib.ExitStack() as stack:
        for v in variants:
            v.child = stack.enter_context(_process(
                [__file__, "--child", url, "--", *v.args], envs[v.label]))
            _process_run(v, url, envs[v.label])  # warms the bytecode cache; not counted
            v.process_cpu.clear()
            v.phases.clear()
            _in_process_run(v)  # the child's imports; not counted
        _quiet_count(counter)
        counter.take_remote()
        rng = random.Random(8)
        for i in range(runs):
            for v in variants:
                _random_phase(rng)
                v.in_process.append(_in_process_run(v))
                v.in_process_sdo.append(_quiet_count(counter))
                _random_phase(rng)
                v.process.append(_process_run(v, url, envs[v.label]))
                v.process_sdo.append(_quiet_count(counter))
                v.remote += counter.take_remote()
            print(f"run {i + 1}/{runs}: " + "  ".join(
                f"{v.label}: {v.in_process[-1] * 1000:.0f}/{v.process[-1] * 1000:.0f} ms "
                f"{v.in_process_sdo[-1]}/{v.process_sdo[-1]} SDO" for v in variants),
                flush=True)


def _p90(values: list[float]) -> float:
    return statistics.quantiles(values, n=10)[-1] if len(values) > 1 else values[0]


def _report(variants: list[Variant], runs: int) -> None:
    print(f"\n{runs} runs each, interleaved; times in ms (median / p90), SDO requests counted "
          "on the bus (median, min-max); CPU: user + system time of the process (median)")
    print(f"{'variant':<44} {'in-process':>16} {'SDO':>10}   {'as a process':>16} {'SDO':>10}"
          f" {'CPU':>5}")
    for v in variants:
        print(f"{v.label:<44} {statistics.median(v.in_process) * 1000:7.0f} / "
              f"{_p90(v.in_process) * 1000:6.0f} {statistics.median(v.in_process_sdo):4g} "
              f"({min(v.in_process_sdo)}-{max(v.in_process_sdo)})   "
              f"{statistics.median(v.process) * 1000:7.0f} / {_p90(v.process) * 1000:6.0f} "
              f"{statistics.median(v.process_sdo):4g} "
              f"({min(v.process_sdo)}-{max(v.process_sdo)}) "
              f"{statistics.median(v.process_cpu) * 1000:5.0f}")
    print("remote requests (RTR) per status, mean: " + ", ".join(
        f"{v.label} {v.remote / (2 * runs):.1f}" for v in variants))
    print("\nas a process, where the time goes (median ms): interpreter start, imports, "
          "main(), exit")
    for v in variants:
        print(f"  {v.label:<42} " + "  ".join(
            f"{name} {statistics.median(p[i] for p in v.phases) * 1000:5.0f}"
            for i, name in enumerate(PHASE_NAMES)))
    base = variants[-1]
    if base.label.startswith("old"):
        print(f"\nratios to {base.label} (medians):")
        for v in variants[:-1]:
            print(f"  {v.label:<42} in-process x{_ratio(v.in_process, base.in_process)}  "
                  f"process x{_ratio(v.process, base.process)}  "
                  f"SDO x{_ratio(v.process_sdo, base.process_sdo)}  "
                  f"CPU x{_ratio(v.process_cpu, base.process_cpu)}")


def _ratio(values: list[float] | list[int], base: list[float] | list[int]) -> str:
    return f"{statistics.median(values) / max(1e-9, statistics.median(base)):.2f}"


# -- monitor: time to the first row, and sensor vs twin in a stroke --------------------------
def _monitor(src: str, url: str, env: dict[str, str], duration: float
             ) -> tuple[subprocess.Popen[str], list[tuple[float, str]], threading.Event]:
    """``monitor --json`` as a process; its lines with their times since the start, and an
    event set at its first row (the old source tree has no ``--count``)."""
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "sva.cli.svamaster", "monitor", "--json",
                             "--duration", str(duration), "--bus", url], env=env, text=True,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    lines: list[tuple[float, str]] = []
    first_row = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append((time.perf_counter() - start, line))
            if line.startswith("{"):
                first_row.set()
        first_row.set()  # ended without a row

    threading.Thread(target=read, daemon=True).start()
    return proc, lines, first_row


def _stroke_report(label: str, lines: list[tuple[float, str]]) -> None:
    import json

    rows = [json.loads(text) for _, text in lines if text.startswith("{") and '"state"' in text]
    if not rows:
        print(f"  {label}: no rows; its output: {''.join(t for _, t in lines)[-400:]!r}")
        return
    moving = [r for r in rows if r["state"] in ("S9_CLOSING", "S10_OPENING")
              and r["position"] is not None and r["twin_position"] is not None]
    # signed: the twin's own error in a stroke is systematic (it runs open loop), a twin of
    # another sample than the sensor's scatters by up to the distance moved meanwhile
    gaps = sorted(r["position"] - r["twin_position"] for r in moving)
    first = next(t for t, text in lines if text.startswith("{"))
    text = "no row in motion" if not gaps else (
        f"position - twin in the stroke: median {statistics.median(gaps):+.2f} deg, "
        f"p10..p90 {gaps[int(0.1 * (len(gaps) - 1))]:+.2f}..{gaps[int(0.9 * (len(gaps) - 1))]:+.2f}"
        f" (scatter {gaps[int(0.9 * (len(gaps) - 1))] - gaps[int(0.1 * (len(gaps) - 1))]:.2f}), "
        f"{len(moving)} rows")
    print(f"  {label:<40} first row after {first * 1000:5.0f} ms; {text}")


def _stroke(url: str, env: dict[str, str], command: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "sva.cli.svamaster", command, "--bus", url,
                           "--timeout", "30"], env=env, capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise SystemExit(f"svamaster {command} failed: {proc.stderr}")
    return proc.stdout.strip()


def _first_rows(url: str, srcs: list[tuple[str, str]], cache: str | None, runs: int) -> None:
    """Time from the process start to the first row of ``monitor --json``, each source tree
    in turn, ``runs`` times (the process is stopped at its first row)."""
    times: dict[str, list[float]] = {label: [] for label, _ in srcs}
    for _ in range(runs):
        for label, src in srcs:
            proc, lines, first_row = _monitor(src, url, _env(src, cache), 30.0)
            first_row.wait(60)
            proc.terminate()
            proc.wait(60)
            first = [t for t, text in lines if text.startswith("{")]
            if first:
                times[label].append(first[0])
    print(f"\nmonitor: time to the first row as a process ({runs} runs each, interleaved; "
          "median / p90 ms)")
    for label, values in times.items():
        if values:
            print(f"  {label:<40} {statistics.median(values) * 1000:6.0f} / "
                  f"{_p90(values) * 1000:6.0f}")


def _monitor_stroke(url: str, srcs: list[tuple[str, str]], cache: str | None) -> None:
    """Every monitor at once, over the same stroke: the second opening, the twin trained by
    a first open and close (before, its own error in the stroke is a degree or two)."""
    env = _env(SRC, cache)
    print("\nmonitor --json over the same stroke (processes started together): "
          f"{_stroke(url, env, 'open')}; {_stroke(url, env, 'close')} (training); then")
    monitors = [(label, *_monitor(src, url, _env(src, cache), 18.0)) for label, src in srcs]
    time.sleep(4.0)  # a bench, not a test: the monitors start (slowly here), then the stroke
    print(f"  {_stroke(url, env, 'open')}")
    for label, proc, lines, _ in monitors:  # they end by their --duration
        proc.wait(60)
        _stroke_report(label, lines)


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        child_main(sys.argv[2], sys.argv[4:])
        return
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--old-src", default=DEFAULT_OLD_SRC if Path(DEFAULT_OLD_SRC).is_dir()
                        else None, help="a source tree with the code to compare with ('' for "
                        "none; default /work/main/src if it exists)")
    parser.add_argument("--no-bytecode-cache", action="store_true")
    parser.add_argument("--no-stroke", action="store_true",
                        help="skip the monitors over a stroke")
    args = parser.parse_args()
    import can

    from sva.bus import open_bus

    env = _env(SRC, None)
    with tempfile.TemporaryDirectory(prefix="bench-status-") as tmp, \
            _process(["-m", "sva.cli.svahub", "--port", "0"], env) as hub:
        url = _wait_line(hub, "ws://", 60)
        with _process(["-m", "sva.cli.svanode", "--node-id", f"0x{NODE_ID:02X}", "--bus",
                       url, "--params", "none"], env) as node:
            _wait_line(node, f"svanode: node 0x{NODE_ID:02X} on ", 60)
            bus = open_bus(url)
            counter = SdoCounter()
            notifier = can.Notifier(bus, [counter], timeout=0.05)
            variants = _variants(args.old_src or None)
            cache = None if args.no_bytecode_cache else tmp
            try:
                _bench(url, variants, counter, args.runs, cache)
            finally:
                notifier.stop()
                bus.shutdown()
            _report(variants, args.runs)
            if not args.no_stroke:
                srcs = [("monitor", SRC)]
                if args.old_src:
                    srcs.append((f"old monitor ({args.old_src})", args.old_src))
                _first_rows(url, srcs, cache, max(3, args.runs // 2))
                _monitor_stroke(url, srcs, cache)


if __name__ == "__main__":
    main()
