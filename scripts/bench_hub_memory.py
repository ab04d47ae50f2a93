#!/usr/bin/env python3
"""The CAN hub's memory (RSS) under connection churn and a flood into clients that never read.

    PYTHONPATH=src python scripts/bench_hub_memory.py [--cycles 2000] [--flood 60]

Runs ``svahub --port 0`` as a child process and reads its resident set size from
/proc/PID/status (Linux):

1. after start-up and one client (baseline);
2. after ``--cycles`` connect/disconnect cycles (bus request, one frame, close);
3. during and after a ``--flood``-second flood: one client sends frames as fast as it can and
   never reads; a second client connects and never reads (each time the hub drops it, another
   takes its place); a third reads everything. Sampled every second.

Prints the figures, the hub's limits (its defaults unless given: --queue-size ...) and how many
never-reading clients the hub dropped. Timing and memory figures belong here, not in tests.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from bus.rawws import PING, RawClient, ws_frame
from sva.bus import HubLimits, open_bus

SRC = str(Path(__file__).resolve().parents[1] / "src")


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def clients(port: int) -> int:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5) as answer:
        text = answer.read().decode()
    return int(text.rsplit(":", 1)[1].split()[0])


def wait_no_clients(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while clients(port) and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the hub's status page, bounded by the deadline


def start_hub(extra: list[str], src: str = SRC) -> tuple[subprocess.Popen[str], str, int]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "sva.cli.svahub", "--port", "0", "-q", *extra],
        stdout=subprocess.PIPE, text=True, env=env,
    )
    assert proc.stdout is not None
    url = proc.stdout.readline().strip()
    port = int(url.rsplit(":", 1)[1].strip("/"))
    return proc, url, port


def churn(url: str, cycles: int) -> float:
    started = time.monotonic()
    msg = can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False)
    for _ in range(cycles):
        bus = open_bus(url)
        bus.send(msg)
        bus.shutdown()
    return time.monotonic() - started


def flood(url: str, port: int, pid: int, seconds: float) -> dict[str, object]:
    stop = threading.Event()
    sent = [0]
    received = [0]
    dropped = [0]
    reader_dropped = [0]
    samples: list[int] = []

    def flooder() -> None:  # sends and never reads
        bus = open_bus(url)
        msg = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
        try:
            while not stop.is_set():
                bus.send(msg)
                sent[0] += 1
        finally:
            bus.shutdown()

    def reader() -> None:  # reads all it can; a reader slower than the flood is dropped too
        while not stop.is_set():
            bus = open_bus(url)
            try:
                while not stop.is_set():
                    if bus.recv(0.2) is not None:
                        received[0] += 1
            except can.CanOperationError:
                reader_dropped[0] += 1
            finally:
                bus.shutdown()

    def stuck() -> None:  # connects, never reads; replaced when the hub drops it
        while not stop.is_set():
            client = RawClient(port)
            try:
                while not stop.wait(0.5):  # check period, not synchronisation
                    # Never reads; a ping fails once the hub has cut the connection.
                    client.sock.sendall(ws_frame(PING, b"x"))
            except OSError:
                dropped[0] += 1
            finally:
                client.sock.close()

    threads = [threading.Thread(target=f, daemon=True) for f in (reader, stuck, flooder)]
    for t in threads:
        t.start()
    started = time.monotonic()
    while time.monotonic() - started < seconds:
        samples.append(rss_kib(pid))
        stop.wait(1.0)  # the sampling period
    stop.set()
    for t in threads:
        t.join(10)
    return {"sent": sent[0], "received": received[0], "stuck_dropped": dropped[0],
            "reader_dropped": reader_dropped[0], "samples": samples}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--flood", type=float, default=60.0, help="seconds of flood")
    parser.add_argument("--queue-size", type=int, help="svahub --queue-size (default its own)")
    parser.add_argument("--hub-src", default=SRC,
                        help="src/ folder of the svahub to measure (e.g. an older checkout's, "
                        "for comparison; default this one's)")
    args = parser.parse_args(argv)
    extra = [] if args.queue_size is None else ["--queue-size", str(args.queue_size)]
    proc, url, port = start_hub(extra, args.hub_src)
    try:
        limits = HubLimits() if args.queue_size is None else HubLimits(queue_size=args.queue_size)
        print(f"svahub ({args.hub_src}) pid {proc.pid} at {url}")
        print(f"limits (this checkout's defaults, unless --queue-size): {limits}")
        with open_bus(url):
            pass
        base = rss_kib(proc.pid)
        print(f"RSS after start-up and one client: {base / 1024:.1f} MiB")
        took = churn(url, args.cycles)
        wait_no_clients(port)
        after_churn = rss_kib(proc.pid)
        print(f"RSS after {args.cycles} connect/disconnect cycles ({took:.1f} s): "
              f"{after_churn / 1024:.1f} MiB ({(after_churn - base) / 1024:+.1f} MiB); "
              f"clients now {clients(port)}")
        result = flood(url, port, proc.pid, args.flood)
        samples = result["samples"]
        assert isinstance(samples, list)
        wait_no_clients(port)
        after = rss_kib(proc.pid)
        print(f"flood {args.flood:g} s: {result['sent']} frames sent by a client that never "
              f"reads, {result['received']} received by a reading client (dropped as too slow "
              f"{result['reader_dropped']} times); never-reading clients dropped by the hub: "
              f"{result['stuck_dropped']}")
        print(f"RSS during the flood: min {min(samples) / 1024:.1f} MiB, max "
              f"{max(samples) / 1024:.1f} MiB (samples every 1 s: "
              f"{' '.join(f'{s / 1024:.0f}' for s in samples[:: max(1, len(samples) // 12)])})")
        print(f"RSS after the flood (clients gone: {clients(port) == 0}): {after / 1024:.1f} MiB "
              f"({(after - base) / 1024:+.1f} MiB against the baseline)")
    finally:
        proc.terminate()
        proc.wait(15)
    return 0


if __name__ == "__main__":
    sys.exit(main())
