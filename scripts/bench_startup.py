#!/usr/bin/env python3
"""Start-up and memory of svanode against bare canopen LocalNodes (not a test).

    .venv/bin/python scripts/bench_startup.py [--runs 3] [--nodes 12]

For each run, interleaved, on one loopback hub (in this process): start a child process and
time it from ``Popen`` to the last of its boot-up frames (0x700 + node-ID, data 00) seen on
the hub, then read its peak resident set (``VmHWM`` of /proc/PID/status) once it has run a
second past boot-up, and stop it. The children:

* ``svanode --node-id 0x20 --params none`` - a lone node (firmware, world, twin, the device);
* ``svanode --node-id 0x20-0x20`` and ``--node-id 0x20-0x2B`` - a NodeSet of 1 and of N
  nodes in one process (one bus, one receive path, one loop thread);
* a bare ``canopen.LocalNode`` with the same EDS on the same hub, and N of them in one
  process on one network, each sending its boot-up frame itself (``python -c``):
  interpreter, python-can, canopen, the EDS per node, the hub session.

Medians over the runs, and in one table: the lone node against one LocalNode, and the
marginal cost of a node in a set, (T(N) - T(1)) / (N - 1) and likewise for the RSS, against
the same for LocalNodes. Then the import time of the modules that dominate svanode's start
and the peak RSS right after importing them, each in a fresh interpreter (``-X importtime``,
cumulative microseconds of the top-level import): what filterpy (the estimators' Kalman
filters) and the scipy it imports cost as a floor.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

import _benchutil
import can

from sva.bus import Hub
from sva.node.od import default_eds_path

FIRST_ID = 0x20
BOOT_TIMEOUT = 120.0
#: After boot-up: the node is running its loop (svanode) before its peak RSS is read.
SETTLE = 1.0

#: N bare LocalNodes (argv: hub URL, first node-ID, count, EDS) on one network, one process.
_BARE = """
import sys, can, canopen
bus = can.Bus(interface="remote", channel=sys.argv[1])
net = canopen.Network(bus)
net.connect()
first, count = int(sys.argv[2], 0), int(sys.argv[3])
for node_id in range(first, first + count):
    node = canopen.LocalNode(node_id, sys.argv[4])
    net.add_node(node)
    net.send_message(0x700 + node.id, b"\\x00")  # boot-up
sys.stdin.read()  # until the benchmark closes stdin
net.disconnect()
"""

#: Peak RSS (KiB) of a fresh interpreter right after importing argv[1] ('' : nothing).
_IMPORT_RSS = """
import importlib, sys
if sys.argv[1]:
    importlib.import_module(sys.argv[1])
with open("/proc/self/status") as f:
    print(next(line.split()[1] for line in f if line.startswith("VmHWM:")))
"""


@dataclass(frozen=True)
class Kind:
    """One child: svanode (``lone``: the lone-node path, else a NodeSet) or LocalNodes."""

    name: str
    svanode: bool
    count: int
    lone: bool = False


class BootWatch(can.Listener):
    """Sets :attr:`event` when every node-ID of ``ids`` has sent its boot-up frame."""

    def __init__(self, ids: range) -> None:
        self._pending = {0x700 + i for i in ids}
        self._lock = threading.Lock()
        self.event = threading.Event()
        self.at = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        if bytes(msg.data) != b"\x00":
            return
        with self._lock:
            self._pending.discard(msg.arbitration_id)
            if not self._pending and not self.event.is_set():
                self.at = time.perf_counter()
                self.event.set()


def _vm_hwm_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc status")


def _command(kind: Kind, url: str) -> list[str]:
    if not kind.svanode:
        return [sys.executable, "-c", _BARE, url, str(FIRST_ID), str(kind.count),
                str(default_eds_path())]
    ids = (f"0x{FIRST_ID:02X}" if kind.lone
           else f"0x{FIRST_ID:02X}-0x{FIRST_ID + kind.count - 1:02X}")
    return [sys.executable, "-m", "sva.cli.svanode", "--bus", url, "--node-id", ids,
            "--params", "none", "--lss-store", "none", "-q"]


def one_run(hub: Hub, kind: Kind, env: dict[str, str]) -> tuple[float, float]:
    """(seconds from Popen to the last boot-up frame, peak RSS MiB) of one child."""
    bus = hub.open_local_bus()
    watch = BootWatch(range(FIRST_ID, FIRST_ID + kind.count))
    notifier = can.Notifier(bus, [watch], timeout=0.05)
    try:
        t0 = time.perf_counter()
        proc = subprocess.Popen(_command(kind, hub.url), stdin=subprocess.PIPE, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            if not watch.event.wait(BOOT_TIMEOUT):
                raise RuntimeError(f"{kind.name}: not every boot-up in {BOOT_TIMEOUT} s")
            boot = watch.at - t0
            time.sleep(SETTLE)  # the measuring interval before the RSS read, not a sync
            rss = _vm_hwm_kib(proc.pid) / 1024
        finally:
            _benchutil.stop([proc], 10, _benchutil.terminate, drain=True)
    finally:
        notifier.stop()
        bus.shutdown()
    return boot, rss


def import_time_us(module: str) -> int:
    """Cumulative import time of ``module`` in a fresh interpreter (-X importtime)."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"],
                         capture_output=True, text=True, check=True, env=os.environ).stderr
    for line in reversed(out.splitlines()):
        parts = [p.strip() for p in line.split("|")]
        if len(parts) == 3 and parts[2] == module:
            return int(parts[1])
    raise RuntimeError(f"no import time line for {module}")


def import_rss_mib(module: str) -> float:
    """Peak RSS of a fresh interpreter that imported ``module`` ('' : none)."""
    out = subprocess.run([sys.executable, "-c", _IMPORT_RSS, module], capture_output=True,
                         text=True, check=True, env=os.environ).stdout
    return int(out) / 1024


Runs = dict[str, list[tuple[float, float]]]


def measure(kinds: list[Kind], runs: int) -> Runs:
    """(boot-up s, RSS MiB) of each kind in every run, the kinds interleaved in each."""
    results: Runs = {k.name: [] for k in kinds}
    with tempfile.TemporaryDirectory(prefix="sva-bench-") as state, Hub() as hub:
        env = dict(os.environ, SVA_STATE_DIR=state)  # no file of the user's is read
        for _ in range(runs):
            for kind in kinds:  # interleaved: all see the same load
                results[kind.name].append(one_run(hub, kind, env))
    return results


def per_node(results: Runs, one: str, many: str, n: int) -> tuple[float, float]:
    """Median over the runs of (T(n) - T(1)) / (n - 1), boot-up and RSS: each run's two
    children ran one after the other, so their difference cancels a load that changes
    slowly (the difference of two medians would not)."""
    pairs = list(zip(results[one], results[many], strict=True))
    boot = statistics.median((m[0] - o[0]) / (n - 1) for o, m in pairs)
    rss = statistics.median((m[1] - o[1]) / (n - 1) for o, m in pairs)
    return boot, rss


def build_per_node_ms(count: int = 24) -> tuple[float, float, float]:
    """Median ms to build one more node in this process, interleaved: an ActuatorNode of a
    NodeSet (its world, firmware, device, dictionary from the EDS), a bare LocalNode, and
    canopen's import_od of the EDS alone (what a LocalNode is). No bus traffic: the
    marginal cost of a node without the noise of a child process."""
    import canopen
    from canopen.objectdictionary import import_od

    from sva.config.schema import ActuatorConfig
    from sva.node.app import ActuatorNode
    from sva.node.field import NodeSet
    from sva.world import World

    bus = can.Bus(interface="virtual", channel="sva-bench-startup")
    cfg, eds = ActuatorConfig(), str(default_eds_path())
    field = NodeSet(bus)
    times: tuple[list[float], list[float], list[float]] = ([], [], [])
    try:
        for i in range(count + 1):
            t0 = time.perf_counter()
            field.add(ActuatorNode(field.port(), FIRST_ID + i, eds, cfg, io=World(cfg),
                                   use_notifier=False, serial_number=i + 1))
            t1 = time.perf_counter()
            canopen.LocalNode(FIRST_ID + i, eds)
            t2 = time.perf_counter()
            import_od(eds)
            t3 = time.perf_counter()
            if i:  # the first ones fill caches (the detectors' thresholds)
                for series, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                    series.append(dt * 1000)
    finally:
        bus.shutdown()
    a, b, c = (statistics.median(x) for x in times)
    return a, b, c


def report(results: Runs, n: int, runs: int) -> None:
    med = {k: (statistics.median(b for b, _ in v), statistics.median(r for _, r in v))
           for k, v in results.items()}
    print(f"start-up to the last boot-up frame and peak RSS, medians of {runs} runs, "
          "interleaved, loopback hub:")
    for name in med:
        boot, rss = med[name]
        print(f"  {name:22s} boot-up {boot:6.2f} s   RSS {rss:6.1f} MiB")

    def ratio(a: float, b: float) -> str:
        return f"{a / b:5.2f}x" if b > 0 else "  n/a "

    sb, sr = med["svanode lone"]
    bb, br = med["LocalNode x1"]
    print(f"  lone node:     svanode / LocalNode   boot-up {ratio(sb, bb)}   RSS {ratio(sr, br)}")
    per = {}
    for who, one, many in (("svanode", "svanode set x1", f"svanode set x{n}"),
                           ("LocalNode", "LocalNode x1", f"LocalNode x{n}")):
        per[who] = per_node(results, one, many, n)
        print(f"  per node in a set of {n} ({who}): boot-up {per[who][0] * 1000:6.1f} ms   "
              f"RSS {per[who][1]:5.1f} MiB   (median of (T({n}) - T(1)) / {n - 1})")
    print(f"  per node:      svanode / LocalNode   boot-up "
          f"{ratio(per['svanode'][0], per['LocalNode'][0])}   "
          f"RSS {ratio(per['svanode'][1], per['LocalNode'][1])}")
    whole = (med[f"svanode set x{n}"], med[f"LocalNode x{n}"])
    print(f"  {n} nodes:      svanode / LocalNode   boot-up {ratio(whole[0][0], whole[1][0])}"
          f"   RSS {ratio(whole[0][1], whole[1][1])}")


def report_imports() -> None:
    print("import time and peak RSS after the import, fresh interpreter (cumulative):")
    print(f"  {'(python, nothing)':30s} {'':>7s}      {import_rss_mib(''):6.1f} MiB")
    for module in ("canopen", "numpy", "scipy.linalg", "scipy.stats", "filterpy",
                   "filterpy.kalman.kalman_filter", "sva.redundancy.residual",
                   "sva.node.app", "sva.cli.svanode"):
        print(f"  {module:30s} {import_time_us(module) / 1000:7.0f} ms   "
              f"{import_rss_mib(module):6.1f} MiB")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--nodes", type=int, default=12, help="nodes in the set (2..96)")
    args = p.parse_args(argv)
    n = args.nodes
    if not 2 <= n <= 0x7F - FIRST_ID + 1 or args.runs < 1:
        p.error("--nodes must be 2..96 and --runs >= 1")
    kinds = [Kind("svanode lone", True, 1, lone=True), Kind("svanode set x1", True, 1),
             Kind(f"svanode set x{n}", True, n), Kind("LocalNode x1", False, 1),
             Kind(f"LocalNode x{n}", False, n)]
    report(measure(kinds, args.runs), n, args.runs)
    actuator, local, od = build_per_node_ms()
    print(f"building one more node in one process (median of 24, interleaved): ActuatorNode "
          f"{actuator:.1f} ms, LocalNode {local:.1f} ms ({actuator / local:.2f}x), "
          f"canopen import_od of the EDS alone {od:.1f} ms")
    report_imports()
    return 0


if __name__ == "__main__":
    sys.exit(main())
