#!/usr/bin/env python3
"""The hub's cost per node, with and without hub-side receive filters (not a test).

    PYTHONPATH=src .venv/bin/python scripts/bench_hub_filters.py [--seconds 4]
        [--nodes 4,8,12] [--per-process 4] [--line]

1. **Hub CPU per node**: ``svahub`` in a process of its own; N nodes (``ActuatorNode`` on a
   ``ReconnectingHubBus`` each, one hub session per node as N ``svanode`` processes have,
   ``--per-process`` nodes per child process to spare memory and start-up), operational and
   at rest (valves closed); a master session that reads every frame (as ``svamaster
   monitor``). For each N, once with the nodes' receive filters (``receive_filters=True``,
   what svanode does: the node's ``set_filters()`` reaches the hub) and once without: the
   hub's CPU from /proc/PID/stat over ``--seconds``, frames in/s (sent by clients) and frame
   copies out/s (relayed to clients) from the hub's ``/stats``. Both variants of one N run
   back to back, so read the ratio.
2. ``--line``: bench_field's section 3 (12 nodes of a NodeSet on one hub client at 50 kbit/s)
   with the deepest transmit buffer per identifier and per sender recorded (docs/hub.md).

Absolute CPU figures depend on what else the machine runs; the ratios within a run are what
to read.
"""

from __future__ import annotations

import argparse
import collections
import http.client
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import _benchutil
import can

SRC = str(Path(__file__).resolve().parents[1] / "src")
sys.path.insert(0, SRC)

from sva.bus.remote import HubClientBus  # noqa: E402

FIRST_ID = 1
OPEN = 1  # sva.profile.Command.OPEN (checked in main)


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (SRC, os.environ.get("PYTHONPATH")) if p))


def _proc_cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stats(url: str) -> dict[str, Any]:
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname or "", parts.port, timeout=5.0)
    try:
        conn.request("GET", "/stats")
        doc: dict[str, Any] = json.loads(conn.getresponse().read())
        return doc
    finally:
        conn.close()


def child(url: str, first: int, count: int, filters: bool) -> int:
    """A child process: ``count`` nodes from ``first``, each on its own hub session, until
    stdin closes."""
    from sva.bus.remote import ReconnectingHubBus
    from sva.config.schema import ActuatorConfig
    from sva.node.app import ActuatorNode
    from sva.node.od import default_eds_path
    from sva.world import World

    nodes, buses = [], []
    for node_id in range(first, first + count):
        cfg = ActuatorConfig(seed=node_id)
        bus = ReconnectingHubBus(url)
        buses.append(bus)
        nodes.append(ActuatorNode(bus, node_id, default_eds_path(), cfg, io=World(cfg),
                                  serial_number=0x1000 + node_id, receive_filters=filters))
    for node in nodes:
        node.start()
    print("ready", flush=True)
    try:
        sys.stdin.read()  # until the parent closes it
    finally:
        for node in nodes:
            node.stop()
        for bus in buses:
            bus.shutdown()
    return 0


class _Counter(threading.Thread):
    """The master: reads every frame (a monitor), counts them."""

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(daemon=True)
        self.bus, self.count, self.stop = bus, 0, threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            if self.bus.recv(0.1) is not None:
                self.count += 1


def hub_cost(n: int, filters: bool, seconds: float, per_process: int,
             moving: bool = False) -> dict[str, Any]:
    hub = subprocess.Popen([sys.executable, "-m", "sva.cli.svahub", "--port", "0", "-q"],
                           stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, env=_env())
    children: list[subprocess.Popen[str]] = []
    try:
        assert hub.stdout is not None
        url = hub.stdout.readline().strip()
        if not url.startswith("ws://"):
            raise RuntimeError(f"svahub did not start: {url!r}")
        first = FIRST_ID
        while first < FIRST_ID + n:
            count = min(per_process, FIRST_ID + n - first)
            children.append(subprocess.Popen(
                [sys.executable, __file__, "--child", url, str(first), str(count),
                 str(int(filters))], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL, text=True, env=_env()))
            first += count
        for proc in children:
            line = proc.stdout.readline() if proc.stdout else ""
            if line.strip() != "ready":
                raise RuntimeError(f"a node process did not start: {line!r}")
        master = HubClientBus(url)
        counter = _Counter(master)
        counter.start()
        try:
            master.send(can.Message(arbitration_id=0x000, data=b"\x01\x00",
                                    is_extended_id=False))  # NMT start all: TPDOs at rest
            for node_id in range(FIRST_ID, FIRST_ID + n) if moving else ():
                # 0x2000 = OPEN by expedited SDO download (the answers are not waited for)
                master.send(can.Message(arbitration_id=0x600 + node_id, is_extended_id=False,
                                        data=bytes([0x2F, 0x00, 0x20, 0x00, OPEN, 0, 0, 0])))
            threading.Event().wait(1.5)  # settle (a measuring interval, not a synchronisation)
            s0, c0, m0, t0 = _stats(url), _proc_cpu(hub.pid), counter.count, time.monotonic()
            threading.Event().wait(seconds)
            s1, c1, m1, t1 = _stats(url), _proc_cpu(hub.pid), counter.count, time.monotonic()
        finally:
            counter.stop.set()
            counter.join(2)
            master.shutdown()
    finally:
        _benchutil.stop(children, 20, _benchutil.close_stdin, drain=False)
        hub.terminate()
        hub.wait(timeout=20)
    wall = t1 - t0
    h0, h1 = s0["hub"], s1["hub"]
    return {"n": n, "filters": filters, "hub_cpu_pct": 100 * (c1 - c0) / wall,
            "frames_in_per_s": (h1["frames_in"] - h0["frames_in"]) / wall,
            "frames_out_per_s": (h1["frames_out"] - h0["frames_out"]) / wall,
            "filtered_per_s": (h1["frames_filtered"] - h0["frames_filtered"]) / wall,
            "master_per_s": (m1 - m0) / wall, "clients": s1["clients"]}


def line_depths(seconds: float) -> None:
    """bench_field's 12-node line with the deepest transmit buffers recorded."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_field

    from sva.bus import wiretime

    submit = wiretime.Line.submit
    per_id: collections.Counter[str] = collections.Counter()
    per_sender: collections.Counter[int] = collections.Counter()

    def recording(self: wiretime.Line, sender: Any, can_id: int, *args: Any,
                  **kwargs: Any) -> bool:
        ok = submit(self, sender, can_id, *args, **kwargs)
        q = self._queues.get((sender, can_id, bool(kwargs.get("extended", False))))
        per_id[f"0x{can_id:03X}"] = max(per_id[f"0x{can_id:03X}"], len(q) if q else 0)
        per_sender[id(sender)] = max(per_sender[id(sender)], self._pending.get(sender, 0))
        return ok

    wiretime.Line.submit = recording  # type: ignore[method-assign]
    try:
        ll = bench_field.line_load(seconds)
    finally:
        wiretime.Line.submit = submit  # type: ignore[method-assign]
    for phase in ("rest", "moving"):
        st, offered = ll[phase]
        tpdo1 = st.latency.get("TPDO1")
        p99 = f"{tpdo1.p99 * 1e3:.0f} ms" if tpdo1 else "-"
        print(f"  {phase:7s}: load {100 * st.load:5.1f} %, {st.frames_per_s:4.0f} frames/s "
              f"(offered {offered:4.0f}), {st.dropped} dropped in all, TPDO1 p99 {p99}")
    print(f"  deepest buffer per identifier: {per_id.most_common(3)}; deepest per sender "
          f"(frames waiting in all): {sorted(per_sender.values(), reverse=True)}")


def _ratio(rows: dict[tuple[int, bool], dict[str, Any]], n: int, key: str) -> float:
    return float(rows[n, True][key] / max(1e-9, rows[n, False][key]))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["--child"]:
        url, first, count, filters = args[1:5]
        return child(url, int(first), int(count), filters == "1")
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--nodes", default="4,8,12", help="values of N, comma-separated")
    p.add_argument("--per-process", type=int, default=4)
    p.add_argument("--moving", action="store_true",
                   help="valves opening (a stroke takes about 10 s) instead of at rest")
    p.add_argument("--line", action="store_true", help="also section 2")
    opts = p.parse_args(args)
    from sva.profile import Command
    assert int(Command.OPEN) == OPEN
    print(f"CPU count {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}; "
          f"{opts.seconds:g} s per point, nodes operational, "
          f"{'valves opening' if opts.moving else 'at rest (valves closed)'}")
    print("\n1. Hub CPU with N nodes, without and with hub-side receive filters:")
    print("     N  filters  hub CPU %  per node %  frames in/s  copies out/s  filtered/s"
          "  master/s")
    rows: dict[tuple[int, bool], dict[str, Any]] = {}
    for n in (int(x) for x in opts.nodes.split(",")):
        for filters in (False, True):
            r = hub_cost(n, filters, opts.seconds, opts.per_process, opts.moving)
            rows[n, filters] = r
            print(f"  {n:4d}  {'yes' if filters else 'no':>7s}  {r['hub_cpu_pct']:9.1f}  "
                  f"{r['hub_cpu_pct'] / n:10.2f}  {r['frames_in_per_s']:11.0f}  "
                  f"{r['frames_out_per_s']:12.0f}  {r['filtered_per_s']:10.0f}  "
                  f"{r['master_per_s']:8.0f}", flush=True)
    print("  with / without filters: " + ", ".join(
        f"N={n}: CPU {_ratio(rows, n, 'hub_cpu_pct'):.2f}x, "
        f"copies out {_ratio(rows, n, 'frames_out_per_s'):.2f}x" for n, f in rows if f))
    if opts.line:
        print("\n2. bench_field's 12-node line at 50 kbit/s, deepest transmit buffers:")
        line_depths(opts.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
