"""Heartbeat-consumer timeouts of a loaded node, the consumer as it was against as it is now.

    PYTHONPATH=src python scripts/bench_hb_consumer.py --seconds 10 --rounds 2

A loopback hub (svahub) and a master (``--master-child``: it beats as node 1 every 50 ms and
reports its own send gaps over the consumer time) run in their own processes, bound to
127.0.0.1; the device runs here with ``--hogs`` CPU-bound threads and a coarse GIL switch
interval, which starve its receive thread. The device's 0x1016 consumer time is 100 ms. Each
round runs the consumer "old" (a frame stamped when it is handed over, no receive watch) and
"new" (the frame's receive timestamp, timeouts held back while the receive thread is behind)
for ``--seconds`` each and prints the timeouts it declared. A timeout is false unless the
master (or the hub, which stamps the frames) was late itself: the master's own gaps are
printed at the end. Absolute figures depend on the machine's load; compare within one run.
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

import sva.node.supervision as supervision
from sva.bus.spec import open_bus
from sva.node.device import CanopenDevice
from sva.node.od import default_eds_path

CONSUMER_MS = 100
PERIOD = 0.05


class _Timeouts(logging.Handler):
    count = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "timed out" in record.getMessage():
            _Timeouts.count += 1


def master_child(url: str, seconds: float) -> None:
    bus = open_bus(url)
    end = time.monotonic() + seconds
    due = last = time.monotonic()
    gaps, worst = 0, 0.0
    pause = threading.Event()
    while time.monotonic() < end:
        bus.send(can.Message(arbitration_id=0x701, data=[0x05], is_extended_id=False))
        now = time.monotonic()
        worst = max(worst, now - last)
        gaps += now - last > CONSUMER_MS / 1000
        last = now
        due += PERIOD
        pause.wait(max(0.0, due - time.monotonic()))  # pacing the beats, not synchronising
    print(f"master: {gaps} own send gaps > {CONSUMER_MS} ms, worst {worst * 1000:.0f} ms",
          flush=True)
    bus.shutdown()


def run(url: str, mode: str, seconds: float, hogs: int) -> tuple[int, int]:
    bus = open_bus(url)
    device = CanopenDevice(bus, 5, default_eds_path())
    device.start()
    original = supervision.frame_receive_time
    if mode == "old":  # the consumer as it was: the handover time, no receive watch
        device._supervision.receive = None
        supervision.frame_receive_time = lambda timestamp, now, wall: now
    device.set_value(0x1016, 1, (1 << 16) | CONSUMER_MS)
    device._supervision.configure()
    _Timeouts.count = 0
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            device.process()
            stop.wait(0.005)

    def hog() -> None:
        x = 0
        while not stop.is_set():
            for i in range(20000):
                x += i * i

    threads = [threading.Thread(target=f, daemon=True) for f in (loop, *[hog] * hogs)]
    for thread in threads:
        thread.start()
    stop.wait(seconds)  # the measurement window
    stop.set()
    for thread in threads:
        thread.join(2.0)
    deferred = device.heartbeat_consumer.deferred
    device.stop()
    supervision.frame_receive_time = original
    bus.shutdown()
    return _Timeouts.count, deferred


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--hogs", type=int, default=3)
    parser.add_argument("--switch-interval", type=float, default=0.04)
    parser.add_argument("--master-child", nargs=2, metavar=("URL", "SECONDS"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.master_child:
        master_child(args.master_child[0], float(args.master_child[1]))
        return
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {"PYTHONPATH": src, "PATH": "/usr/bin:/bin"}
    hub = subprocess.Popen([sys.executable, "-m", "sva.cli.svahub", "--port", "0"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        assert hub.stdout is not None
        url = hub.stdout.readline().strip()
        if not url.startswith("ws://127.0.0.1:"):
            raise SystemExit(f"svahub did not start: {url!r}")
        total = args.seconds * 2 * args.rounds + 2.0
        master = subprocess.Popen([sys.executable, __file__, "--master-child", url, str(total)],
                                  env=env, stdout=subprocess.PIPE, text=True)
        counter = _Timeouts()
        logging.getLogger("sva.node.heartbeat").addHandler(counter)
        logging.getLogger().setLevel(logging.ERROR)
        logging.getLogger("sva.node.heartbeat").setLevel(logging.WARNING)
        sys.setswitchinterval(args.switch_interval)
        for number in range(args.rounds):
            for mode in ("old", "new"):
                count, deferred = run(url, mode, args.seconds, args.hogs)
                print(f"round {number} {mode}: {count} timeouts in {args.seconds:g} s "
                      f"({deferred} held back)", flush=True)
        out, _ = master.communicate(timeout=total + 30.0)
        print(out.strip())
    finally:
        hub.terminate()
        hub.wait(timeout=10.0)


if __name__ == "__main__":
    main()
