#!/usr/bin/env python3
"""Start-up and memory of svanode against a bare canopen LocalNode (not a test).

    .venv/bin/python scripts/bench_startup.py [--runs 5]

For each run, interleaved, on one loopback hub (in this process): start a child process and
time it from ``Popen`` to its boot-up frame (0x700 + node-ID, data 00) seen on the hub, then
read its peak resident set (``VmHWM`` of /proc/PID/status) once it has run a second past
boot-up, and stop it. The children:

* ``svanode --node-id 0x20 --params none`` (firmware, world, twin, the device);
* a bare ``canopen.LocalNode`` with the same EDS on the same hub, which sends its boot-up
  frame itself (``python -c``): interpreter, python-can, canopen, the EDS, the hub session.

Medians over the runs and the ratios, in one run (the machine is shared: read the ratios).
Then the import time of the modules that dominate svanode's start, each in a fresh
interpreter (``-X importtime``, cumulative microseconds of the top-level import).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import threading
import time

import can

from sva.bus import Hub
from sva.node.od import default_eds_path

NODE_ID = 0x20
BOOT_TIMEOUT = 60.0
#: After boot-up: the node is running its loop (svanode) before its peak RSS is read.
SETTLE = 1.0

_BARE = """
import sys, can, canopen
bus = can.Bus(interface="remote", channel=sys.argv[1])
net = canopen.Network(bus)
net.connect()
node = canopen.LocalNode(int(sys.argv[2], 0), sys.argv[3])
net.add_node(node)
net.send_message(0x700 + node.id, b"\\x00")  # boot-up
sys.stdin.read()  # until the benchmark closes stdin
net.disconnect()
"""


class BootWatch(can.Listener):
    def __init__(self, node_id: int) -> None:
        self._cob = 0x700 + node_id
        self.event = threading.Event()
        self.at = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        boot = msg.arbitration_id == self._cob and bytes(msg.data) == b"\x00"
        if boot and not self.event.is_set():
            self.at = time.perf_counter()
            self.event.set()


def _vm_hwm_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc status")


def _command(kind: str, url: str) -> list[str]:
    if kind == "svanode":
        return [sys.executable, "-m", "sva.cli.svanode", "--bus", url, "--node-id",
                f"0x{NODE_ID:02X}", "--params", "none", "-q"]
    return [sys.executable, "-c", _BARE, url, str(NODE_ID), str(default_eds_path())]


def one_run(hub: Hub, kind: str) -> tuple[float, float]:
    """(seconds to boot-up, peak RSS MiB) of one child."""
    bus = hub.open_local_bus()
    watch = BootWatch(NODE_ID)
    notifier = can.Notifier(bus, [watch], timeout=0.05)
    try:
        t0 = time.perf_counter()
        proc = subprocess.Popen(_command(kind, hub.url), stdin=subprocess.PIPE,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            if not watch.event.wait(BOOT_TIMEOUT):
                raise RuntimeError(f"{kind}: no boot-up in {BOOT_TIMEOUT} s")
            boot = watch.at - t0
            time.sleep(SETTLE)  # the measuring interval before the RSS read, not a sync
            rss = _vm_hwm_kib(proc.pid) / 1024
        finally:
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=5)
    args = p.parse_args(argv)
    results: dict[str, list[tuple[float, float]]] = {"svanode": [], "localnode": []}
    with Hub() as hub:
        for _ in range(args.runs):
            for kind in results:  # interleaved: both see the same load
                results[kind].append(one_run(hub, kind))
    med = {k: (statistics.median(b for b, _ in v), statistics.median(r for _, r in v))
           for k, v in results.items()}
    print(f"start-up to boot-up frame and peak RSS, {args.runs} runs each, interleaved, "
          "loopback hub:")
    for kind, label in (("svanode", "svanode  "), ("localnode", "LocalNode")):
        boot, rss = med[kind]
        print(f"  {label} boot-up {boot:5.2f} s   RSS {rss:6.1f} MiB")
    print(f"  ratio svanode / LocalNode: boot-up {med['svanode'][0] / med['localnode'][0]:.2f}"
          f"   RSS {med['svanode'][1] / med['localnode'][1]:.2f}")
    print("import time, fresh interpreter (cumulative):")
    for module in ("canopen", "sva.cli.svanode", "sva.node.app", "scipy.stats",
                   "sva.redundancy.residual", "filterpy.kalman"):
        print(f"  {module:26s} {import_time_us(module) / 1000:7.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
