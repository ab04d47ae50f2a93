#!/usr/bin/env python3
"""Benchmarks of many nodes on one bus (not tests): all figures measured in one run.

    PYTHONPATH=src .venv/bin/python scripts/bench_field.py [--seconds 4] [--max-n 127]
        [--processes 2] [--skip-processes] [--skip-line] [--keep-going] [--split PERIODS]
        [--src DIR] [--compare OTHER_SRC] [--python PYTHON] [--realtime PRIORITY]

0. **By part** (``--split PERIODS``): one node's period on a fake clock (no real time, no
   waiting) split into the model (I/O exchange + firmware step), the publish (status into the
   dictionary, TPDO change-of-state comparisons and sends), the device timers (two sweeps a
   period) and the rest, in thread CPU microseconds, for N = 1, 12, 32, 64; with the count and
   a digest of every frame the nodes sent (before and after a change that must not change
   what the bus sees print the same digest).

1. **One process**: a :class:`~sva.node.field.NodeSet` of N nodes (N = 1, 2, 4, 8, 12, 16,
   24, 32, 48, 64, 96, 127) on a python-can virtual bus, at 1x, operational (NMT start all,
   default TPDOs), every valve opening (OPEN): CPU of the process per node (% of one
   core), the worst node's loop overruns (% of its steps) and the largest step, over
   ``--seconds`` wall seconds after a 1 s settle. The sweep stops after the first N whose
   worst node overruns more than 10 % (a bound on the run time).
2. **Across processes**: the same N split over ``--processes`` ``svanode --node-id RANGE``
   processes on a loopback hub run in this process: CPU per node from the children's
   /proc/PID/stat, the worst node's overruns from 0x2010 (read by SDO at the start and at the
   end of the window; a node that does not answer counts as failing).
3. **A 12-node line on the modelled 50 kbit/s hub** (``Hub(line=Line(50000))``, the nodes in
   a NodeSet on a hub port, a master on another): bus load, frames/s (per node), latency
   percentiles per COB-ID class and drops, at rest (operational, valves closed) and moving
   (all opening at once).

``--src DIR`` measures the ``sva`` package under DIR (e.g. another checkout's ``src``) instead of
this one's; ``--compare OTHER_SRC`` runs parts 1 and 2 for both, each point in a child process
of its own, the two sources alternating point by point, so that "before" and "after" share
the machine's load of the moment. ``--python PYTHON`` makes "after" the ``sva`` installed for
PYTHON (e.g. the compiled build, ``.venv-fast/bin/python``: ``--src installed`` in its child).

``--realtime PRIORITY`` runs every process that holds nodes under SCHED_FIFO (``svanode
--realtime``; the one-process points then each run in a child process of their own), so that
no other job on the machine holds a loop off the CPU; the hub and this master stay ordinary.

The one-process rows also say what the garbage collector cost in the window: how many
generation-2 collections ran and the longest collection pause (``gc.callbacks``), the usual
cause of a single 100 ms step in a process holding many nodes' object dictionaries.

Absolute figures are noisy on a shared machine; the ratios between rows of one run are what
to read. The largest N "under 1 %" is the largest N of the sweep whose worst node overran
less than 1 % of its steps.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import _benchutil
import can
import canopen


def _src_from_argv(argv: list[str]) -> str:
    """``--src DIR`` (read before ``sva`` is imported: it decides which ``sva`` that is)."""
    for k, arg in enumerate(argv):
        if arg == "--src" and k + 1 < len(argv) and argv[k + 1] == "installed":
            return argv[k + 1]
        if arg == "--src" and k + 1 < len(argv):
            return str(Path(argv[k + 1]).resolve())
        if arg.startswith("--src="):
            return str(Path(arg.split("=", 1)[1]).resolve())
    return str(Path(__file__).resolve().parents[1] / "src")


#: ``--src installed``: the sva installed for this interpreter, no path added.
INSTALLED = "installed"
SRC = _src_from_argv(sys.argv)
if SRC != INSTALLED:
    sys.path.insert(0, SRC)

import sva.node.app  # noqa: E402  (after the --src path)
from sva.bus import Hub, open_bus  # noqa: E402
from sva.bus.wiretime import Line  # noqa: E402
from sva.config.schema import ActuatorConfig  # noqa: E402
from sva.node.app import ActuatorNode  # noqa: E402
from sva.node.field import NodeSet  # noqa: E402
from sva.node.od import default_eds_path  # noqa: E402
from sva.profile import Command, cob  # noqa: E402
from sva.world import World  # noqa: E402

EDS = str(default_eds_path())
#: The optional compiled build (scripts/build_fast.sh) compiles the node and the model: their
#: methods are read-only there, and the split gives the total alone.
COMPILED_NODE = not sva.node.app.__file__.endswith(".py")
SWEEP = (1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96, 127)
FIRST_ID = 1
OPEN = int(Command.OPEN)


def _wait(seconds: float) -> None:
    threading.Event().wait(seconds)  # a measuring interval, not a synchronisation


def _build_set(bus: can.BusABC, n: int, bus_for_nodes: Callable[[NodeSet], can.BusABC] | None
               = None) -> NodeSet:
    field = NodeSet(bus)
    for i in range(n):
        cfg = ActuatorConfig(seed=i + 1)
        port = field.port() if bus_for_nodes is None else bus_for_nodes(field)
        field.add(ActuatorNode(port, FIRST_ID + i, EDS, cfg, io=World(cfg),
                               use_notifier=False, serial_number=0x1000 + i))
    return field


def _start_and_open(send: Callable[[int, bytes], None], ids: range) -> None:
    """NMT start all, then 0x2000 = OPEN to each node by expedited SDO download (unanswered
    here: the answers are not waited for, the loop sees the commands)."""
    send(0x000, bytes([0x01, 0x00]))
    _wait(0.2)
    for node_id in ids:
        send(0x600 + node_id, bytes([0x2F, 0x00, 0x20, 0x00, OPEN, 0, 0, 0]))


class GcPauses:
    """The garbage collector's pauses while installed (``gc.callbacks``), by generation."""

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.longest = [0.0, 0.0, 0.0]
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        gen = info["generation"]
        self.count[gen] += 1
        self.longest[gen] = max(self.longest[gen], time.perf_counter() - self._t0)

    def __enter__(self) -> GcPauses:
        gc.callbacks.append(self)
        return self

    def __exit__(self, *exc: object) -> None:
        gc.callbacks.remove(self)


class _FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _timed(obj: Any, name: str, acc: dict[str, float], key: str) -> None:
    """Wrap ``obj.name`` so that its thread CPU time adds up in ``acc[key]``."""
    inner = getattr(obj, name)

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.thread_time()
        try:
            return inner(*args, **kwargs)
        finally:
            acc[key] += time.thread_time() - t0

    setattr(obj, name, timed)


def work_split(n: int, periods: int) -> dict[str, Any]:
    """What one node's period costs, by part, on a fake clock (no waiting, no real time):
    thread CPU time per node and period of the model (I/O exchange + firmware step), of the
    publish (status into the dictionary, TPDO comparisons and sends), of the device timers
    (two sweeps per period, as the loop runs them) and the rest (step glue); and a digest
    of every frame the nodes sent, which before and after must share."""
    channel = f"bench-split-{uuid.uuid4().hex}"
    bus, master = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    digest, frames, send = hashlib.sha256(), [0], bus.send

    def logged(msg: can.Message, timeout: float | None = None) -> None:
        digest.update(msg.arbitration_id.to_bytes(2, "little") + bytes(msg.data))
        frames[0] += 1
        send(msg, timeout)

    bus.send = logged  # type: ignore[method-assign]
    clock = _FakeClock()
    field = NodeSet(bus, clock=clock)
    for i in range(n):
        cfg = ActuatorConfig(seed=i + 1)
        field.add(ActuatorNode(field.port(), FIRST_ID + i, EDS, cfg, io=World(cfg),
                               use_notifier=False, serial_number=0x1000 + i, clock=clock))
    field.start(thread=False)
    try:
        def master_send(can_id: int, data: bytes) -> None:
            master.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

        _start_and_open(master_send, range(FIRST_ID, FIRST_ID + n))
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not all(  # the receive thread delivered them
                int(node.device.get_value(0x2000, 0)) == OPEN for node in field):
            _wait(0.05)
        master.shutdown()
        for node in field:
            node.begin_run(clock.now)
        acc = {"model": 0.0, "publish": 0.0, "timers": 0.0}

        def run(count: int) -> float:
            t0 = time.thread_time()
            for _ in range(count):
                for _sweep in range(2):
                    clock.now += 0.005
                    for node in field:
                        node.device.process(clock.now)
                field.step(clock.now)
            return time.thread_time() - t0

        run(100)
        if COMPILED_NODE:  # its methods cannot be wrapped: the total alone
            acc = {}
        else:
            for node in field:
                _timed(node.io, "exchange", acc, "model")
                _timed(node.firmware, "step", acc, "model")
                _timed(node, "_publish", acc, "publish")
                _timed(node.device, "process", acc, "timers")
        total = run(periods)
    finally:
        field.stop()
        bus.shutdown()
    per = 1e6 / periods / n
    out: dict[str, Any] = {k: v * per for k, v in acc.items()}
    out.update(n=n, total=total * per, frames=frames[0], digest=digest.hexdigest()[:16],
               other=(total - sum(acc.values())) * per if acc else None)
    return out


def one_process(n: int, seconds: float) -> dict[str, Any]:
    channel = f"bench-field-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    field = _build_set(bus, n)
    field.start()
    try:
        def send(can_id: int, data: bytes) -> None:
            master.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

        _start_and_open(send, range(FIRST_ID, FIRST_ID + n))
        master.shutdown()  # nobody reads it: do not let it queue every frame
        _wait(1.0)
        steps0 = [node.stats.steps for node in field]
        over0 = [node.stats.overruns for node in field]
        max0 = [node.stats.max_step_us for node in field]
        for node in field:  # the window's own largest step (the settle's start-up aside)
            node.stats.max_step_us = 0
        cpu0, t0 = time.process_time(), time.monotonic()
        with GcPauses() as pauses:
            _wait(seconds)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
        steps = [node.stats.steps - s for node, s in zip(field, steps0, strict=True)]
        over = [node.stats.overruns - o for node, o in zip(field, over0, strict=True)]
        max_step = max(node.stats.max_step_us for node in field)
        for node, m in zip(field, max0, strict=True):
            node.stats.max_step_us = max(m, node.stats.max_step_us)
    finally:
        field.stop()
        bus.shutdown()
    worst = max(o / max(1, s) for o, s in zip(over, steps, strict=True))
    return {"n": n, "cpu_pct_per_node": 100 * cpu / wall / n, "cpu_pct": 100 * cpu / wall,
            "worst_overrun_pct": 100 * worst, "max_step_ms": max_step / 1000,
            "steps_per_s": min(steps) / wall, "gc2": pauses.count[2],
            "gc_max_ms": 1000 * max(pauses.longest), "gc2_max_ms": 1000 * pauses.longest[2]}


def _proc_cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _loop_counters(net: canopen.Network, od: canopen.ObjectDictionary,
                   ids: range) -> dict[int, tuple[int, int] | None]:
    out: dict[int, tuple[int, int] | None] = {}
    for node_id in ids:
        node = net.nodes.get(node_id)
        if node is None:
            node = canopen.RemoteNode(node_id, od)
            node.sdo.RESPONSE_TIMEOUT = 2.0
            net.add_node(node)
        try:
            steps = int.from_bytes(node.sdo.upload(0x2010, 2), "little")
            over = int.from_bytes(node.sdo.upload(0x2010, 3), "little")
            out[node_id] = (steps, over)
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError):
            out[node_id] = None
    return out


def across_processes(n: int, seconds: float, processes: int) -> dict[str, Any]:
    per = [n // processes + (1 if k < n % processes else 0) for k in range(processes)]
    per = [p for p in per if p]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (SRC, os.environ.get("PYTHONPATH")) if p and p != INSTALLED))
    od = canopen.import_od(EDS, FIRST_ID)
    ids = range(FIRST_ID, FIRST_ID + n)
    with Hub(port=0) as hub:
        procs, first = [], FIRST_ID
        for count in per:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "sva.cli.svanode", "--bus", hub.url, "--node-id",
                 f"{first}-{first + count - 1}", "--serial", str(0x1000 + first),
                 "--params", "none", "--lss-store", "none", "-q", *REALTIME],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                text=True, env=env))
            first += count
        bus = open_bus(hub.url)
        net = canopen.Network(bus)
        net.connect()
        try:
            for proc in procs:  # the banner: every node of the process is up
                line = proc.stdout.readline() if proc.stdout else ""
                if not line.startswith("svanode:"):
                    raise RuntimeError(f"svanode did not start: {line!r}")
            _start_and_open(net.send_message, ids)
            # This master reads only SDO answers (the loop counters): it asks the hub for
            # those alone, so the hub does not relay it every node's PDOs and heartbeats
            # (a monitoring master would take them: that is its cost, not the nodes').
            bus.set_filters([{"can_id": cob.SDO_TX_BASE, "can_mask": 0x780, "extended": False}])
            _wait(1.0)
            c0 = _loop_counters(net, od, ids)
            cpu0, t0 = sum(_proc_cpu(p.pid) for p in procs), time.monotonic()
            hub0 = time.process_time()
            _wait(seconds)
            cpu, wall = sum(_proc_cpu(p.pid) for p in procs) - cpu0, time.monotonic() - t0
            hub_cpu = time.process_time() - hub0
            c1 = _loop_counters(net, od, ids)
        finally:
            net.disconnect()
            bus.shutdown()
            _benchutil.stop(procs, 20, _benchutil.terminate, drain=True)
    worst, silent = 0.0, 0
    for node_id in ids:
        a, b = c0[node_id], c1[node_id]
        if a is None or b is None:
            silent += 1
            continue
        worst = max(worst, (b[1] - a[1]) / max(1, b[0] - a[0]))
    return {"n": n, "processes": len(per), "cpu_pct_per_node": 100 * cpu / wall / n,
            "worst_overrun_pct": 100 * worst if not silent else float("nan"),
            "silent_nodes": silent, "hub_cpu_pct": 100 * hub_cpu / wall}


def line_load(seconds: float, n: int = 12, bitrate: int = 50_000) -> dict[str, Any]:
    """Line statistics at rest and moving, with what the nodes offered in each window."""
    line = Line(bitrate, window=seconds)
    with Hub(port=0, line=line) as hub:
        master = hub.open_local_bus()
        nodes_bus = hub.open_local_bus()
        field = _build_set(nodes_bus, n)
        field.start()
        out: dict[str, Any] = {"n": n, "bitrate": bitrate}
        try:
            def send(can_id: int, data: bytes) -> None:
                master.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

            send(0x000, bytes([0x01, 0x00]))
            for phase in ("rest", "moving"):
                if phase == "moving":
                    for node_id in range(FIRST_ID, FIRST_ID + n):
                        send(0x600 + node_id, bytes([0x2F, 0x00, 0x20, 0x00, OPEN, 0, 0, 0]))
                _wait(1.0)  # settle
                a, t0 = hub.line_stats(), time.monotonic()
                _wait(seconds)  # a stroke takes about 10 s: the valves move all along
                b, t1 = hub.line_stats(), time.monotonic()
                assert a is not None and b is not None
                offered = (b.frames - a.frames + b.dropped - a.dropped) / (t1 - t0)
                out[phase] = (b, offered)
        finally:
            field.stop()
            master.shutdown()
            nodes_bus.shutdown()
    return out


def _print_line(name: str, result: tuple[Any, float], n: int) -> None:
    st, offered = result
    lat = ", ".join(f"{k} p50 {v.p50 * 1e3:.0f}/p99 {v.p99 * 1e3:.0f}/max {v.max * 1e3:.0f}"
                    for k, v in sorted(st.latency.items()) if k.startswith(("TPDO", "HEART")))
    print(f"  {name:7s}: load {100 * st.load:5.1f} %, carried {st.frames_per_s:4.0f} frames/s "
          f"({st.frames_per_s / n:4.1f} per node), offered {offered:4.0f} frames/s "
          f"({offered / n:4.1f} per node), {st.dropped} dropped in all\n"
          f"           latency ms: {lat}")


#: ``--python``: the interpreter of the ``--src installed`` children.
PYTHON = {INSTALLED: sys.executable}
#: ``["--realtime", PRIORITY]`` for every process that holds nodes, or nothing (main() sets it).
REALTIME: list[str] = []


def _child(src: str, args: list[str]) -> dict[str, Any]:
    """One point measured by this script in a child process on the sva under ``src``."""
    python = PYTHON[INSTALLED] if src == INSTALLED else sys.executable
    env = _benchutil.installed_env() if src == INSTALLED else dict(os.environ)
    out = subprocess.run([python, __file__, "--src", src, *args, *REALTIME], check=True,
                         capture_output=True, text=True, stdin=subprocess.DEVNULL,
                         timeout=600, env=env).stdout
    return dict(json.loads(out.strip().splitlines()[-1]))


def _print_one(r: dict[str, Any], label: str = "") -> None:
    print(f"  {label}{r['n']:4d}  {r['cpu_pct_per_node']:9.2f}  {r['cpu_pct']:11.1f}  "
          f"{r['worst_overrun_pct']:16.2f}  {r['max_step_ms']:11.1f}  "
          f"{r['steps_per_s']:7.1f}  {r.get('gc2', 0):4d}  {r.get('gc2_max_ms', 0.0):9.1f}",
          flush=True)


def _print_processes(r: dict[str, Any], label: str = "") -> None:
    print(f"  {label}{r['n']:4d}  {r['cpu_pct_per_node']:9.2f}  {r['worst_overrun_pct']:16.2f}  "
          f"{r['silent_nodes']:12d}  {r.get('hub_cpu_pct', float('nan')):17.1f}", flush=True)


def _split(periods: int, ns: list[int], sources: dict[str, str] | None) -> None:
    print(f"\n0. One node's period by part, on a fake clock ({periods} periods; thread CPU "
          "us per node and period):")
    print(("         " if sources else "") + "     N   total   model  publish  timers  other"
          "  frames  digest")
    for n in ns:
        for label, src in (sources or {"": SRC}).items():
            r = _child(src, ["--split-one", str(n), "--split", str(periods)])
            parts = ("model", "publish", "timers", "other")
            cells = [f"{r[k]:{w}.1f}" if r.get(k) is not None else " " * (w - 1) + "-"
                     for k, w in zip(parts, (6, 7, 6, 5), strict=True)]
            print(f"  {label:7s}{n:4d}  {r['total']:6.1f}  " + "  ".join(cells) +
                  f"  {r['frames']:6d}  {r['digest']}", flush=True)


def _sweep_one_process(sweep: list[int], seconds: float,
                       sources: dict[str, str] | None, keep_going: bool = False) -> None:
    print("\n1. One process (NodeSet, virtual bus):")
    head = ("     N  CPU/node %  CPU total %  worst overruns %  max step ms  steps/s  gc2  "
            "gc2 max ms")
    print(("         " if sources else "") + head)
    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in (sources or {"": SRC})}
    for n in sweep:
        for label in rows:
            if sources or REALTIME:  # (a real-time point: a child of its own, not this one)
                r = _child(sources[label] if sources else SRC,
                           ["--one", str(n), "--seconds", str(seconds)])
            else:
                r = one_process(n, seconds)
            rows[label].append(r)
            _print_one(r, f"{label:7s}" if sources else "")
        if not keep_going and all(rs[-1]["worst_overrun_pct"] > 10.0 for rs in rows.values()):
            break
    for label, rs in rows.items():
        ok = [r["n"] for r in rs if r["worst_overrun_pct"] < 1.0]
        base = rs[0]["cpu_pct_per_node"]
        print(f"  {label + ': ' if label else ''}largest N with worst-node overruns < 1 %: "
              f"{max(ok) if ok else 'none'}; CPU per node relative to N=1: " + ", ".join(
                  f"N={r['n']}: {r['cpu_pct_per_node'] / base:.2f}x" for r in rs))


def _sweep_processes(sweep: list[int], seconds: float, processes: int,
                     sources: dict[str, str] | None, keep_going: bool = False) -> None:
    print(f"\n2. Across {processes} svanode processes on a loopback hub:")
    print(("         " if sources else "")
          + "     N  CPU/node %  worst overruns %  silent nodes  hub+master CPU %")
    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in (sources or {"": SRC})}
    for n in [n for n in sweep if n >= processes]:
        for label in rows:
            if sources:
                r = _child(sources[label], ["--one", str(n), "--seconds", str(seconds),
                                            "--processes", str(processes), "--across"])
            else:
                r = across_processes(n, seconds, processes)
            rows[label].append(r)
            _print_processes(r, f"{label:7s}" if sources else "")
        if not keep_going and not any(rs[-1]["worst_overrun_pct"] <= 10.0
                                      for rs in rows.values()):
            break
    for label, rs in rows.items():
        ok = [r["n"] for r in rs if r["worst_overrun_pct"] < 1.0]
        print(f"  {label + ': ' if label else ''}largest N with worst-node overruns < 1 %: "
              f"{max(ok) if ok else 'none'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=4.0, help="measuring window per N")
    p.add_argument("--max-n", type=int, default=127)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--skip-processes", action="store_true")
    p.add_argument("--skip-line", action="store_true", help="no part 3 (the 50 kbit/s line)")
    p.add_argument("--src", help="the src directory whose sva package to measure")
    p.add_argument("--compare", metavar="OTHER_SRC",
                   help="measure parts 1 and 2 for OTHER_SRC ('before') and --src ('after')")
    p.add_argument("--python", help="with --compare: 'after' is the sva installed for PYTHON")
    p.add_argument("--split", type=int, default=0, metavar="PERIODS",
                   help="first, part 0: each node's period by part on a fake clock, over "
                        "PERIODS periods, for N = 1, 12, 32, 64")
    p.add_argument("--keep-going", action="store_true",
                   help="do not end a sweep at the first N past 10 %% overruns")
    p.add_argument("--realtime", type=int, metavar="PRIORITY",
                   help="processes holding nodes run under SCHED_FIFO at PRIORITY")
    p.add_argument("--one", type=int, help=argparse.SUPPRESS)  # a child's single point
    p.add_argument("--split-one", type=int, help=argparse.SUPPRESS)
    p.add_argument("--across", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.split_one is not None:
        print(json.dumps(work_split(args.split_one, args.split)))
        return 0
    if args.realtime is not None:
        REALTIME[:] = ["--realtime", str(args.realtime)]
    if args.one is not None:  # a child of --compare: one point, as JSON
        if args.realtime is not None and not args.across:  # the nodes run in this process
            from sva.cli.common import enter_realtime

            enter_realtime(args.realtime)
        r = (across_processes(args.one, args.seconds, args.processes) if args.across
             else one_process(args.one, args.seconds))
        print(json.dumps(r))
        return 0
    sweep = [n for n in SWEEP if n <= args.max_n]
    if args.python and not args.compare:
        p.error("--python needs --compare OTHER_SRC (the 'before')")
    if args.python:
        PYTHON[INSTALLED] = os.path.abspath(args.python)  # not resolved: a venv's symlink
    after = INSTALLED + f" ({args.python})" if args.python else SRC
    sources = ({"before": str(Path(args.compare).resolve()),
                "after": INSTALLED if args.python else SRC} if args.compare else None)
    print(f"CPU count {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}; "
          f"{args.seconds:g} s per point, 1x, operational, valves opening; sva from "
          + (f"{sources['before']} (before) and {after} (after)" if sources else SRC))
    if args.split:
        _split(args.split, [n for n in (1, 12, 32, 64) if n <= args.max_n], sources)
    _sweep_one_process(sweep, args.seconds, sources, args.keep_going)
    if not args.skip_processes:
        _sweep_processes(sweep, args.seconds, args.processes, sources, args.keep_going)
    if not args.skip_line:
        print("\n3. A 12-node line on the modelled 50 kbit/s hub (default PDO configuration):")
        ll = line_load(args.seconds)
        _print_line("at rest", ll["rest"], ll["n"])
        _print_line("moving", ll["moving"], ll["n"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
