"""How long ``svamaster status`` takes against a node on the hub, and how many SDO requests
it makes.

    PYTHONPATH=src python scripts/bench_status.py --runs 5

Starts ``svahub --port 0`` and ``svanode --node-id 0x20 --params none`` as processes, then
runs ``svamaster status`` ``--runs`` times in two ways:

* in this process (``sva.cli.svamaster.main``): the time of the command itself, from opening
  the bus to the printed status, without the interpreter start;
* as a process (``python -m sva.cli.svamaster status``): what a person waits for, with the
  interpreter start and the imports (numpy, canopen).

The node has no SDO counter of its own, so the SDO requests are counted on the bus: a
listener on the hub counts the frames to the node's SDO server (COB-ID 0x600 + node-ID)
during each run. The first in-process run pays the EDS parse; all runs are shown.
Prints per run and the medians.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can

from sva.bus import open_bus
from sva.cli import svamaster
from sva.profile.cob import sdo_rx

NODE_ID = 0x20
SRC = str(Path(__file__).resolve().parents[1] / "src")


class SdoCounter(can.Listener):
    def __init__(self) -> None:
        self.count = 0
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == sdo_rx(NODE_ID):
            with self.lock:
                self.count += 1

    def take(self) -> int:
        with self.lock:
            count, self.count = self.count, 0
        return count


def _wait_line(proc: subprocess.Popen[str], text: str, timeout: float) -> str:
    """The first output line of ``proc`` that starts with ``text`` (bounded by ``timeout``)."""
    found: list[str] = []
    done = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(text):
                found.append(line.strip())
                done.set()
                return
        done.set()

    threading.Thread(target=read, daemon=True).start()
    if not done.wait(timeout) or not found:
        raise SystemExit(f"no {text!r} from {proc.args} within {timeout:g} s")
    return found[0]


@contextlib.contextmanager
def _process(args: list[str], env: dict[str, str]) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen([sys.executable, "-m", *args], env=env, text=True,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _quiet_count(counter: SdoCounter) -> int:
    """Wait until no SDO request came for 0.3 s (every frame of the run delivered to the
    counter), then take the count."""
    quiet = threading.Event()
    while True:
        before = counter.count
        quiet.wait(0.3)
        if counter.count == before:
            return counter.take()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (SRC, os.environ.get("PYTHONPATH")) if p), PYTHONUNBUFFERED="1")
    env.pop("SVA_BUS", None)
    with _process(["sva.cli.svahub", "--port", "0"], env) as hub:
        url = _wait_line(hub, "ws://", 60)
        with _process(["sva.cli.svanode", "--node-id", f"0x{NODE_ID:02X}", "--bus", url,
                       "--params", "none"], env) as node:
            _wait_line(node, f"svanode: node 0x{NODE_ID:02X} on ", 60)
            bus = open_bus(url)
            counter = SdoCounter()
            notifier = can.Notifier(bus, [counter], timeout=0.05)
            try:
                _bench(url, env, counter, args.runs)
            finally:
                notifier.stop()
                bus.shutdown()


def _bench(url: str, env: dict[str, str], counter: SdoCounter, runs: int) -> None:
    for label, run in (("in-process", lambda: _in_process(url)),
                       ("process", lambda: _as_process(url, env))):
        times, counts = [], []
        for i in range(runs):
            _quiet_count(counter)
            start = time.perf_counter()
            run()
            elapsed = time.perf_counter() - start
            count = _quiet_count(counter)
            times.append(elapsed)
            counts.append(count)
            print(f"{label:>10} run {i + 1}: {elapsed * 1000:7.1f} ms  {count} SDO requests")
        print(f"{label:>10} median:  {statistics.median(times) * 1000:7.1f} ms  "
              f"{statistics.median(counts):g} SDO requests (min {min(counts)}, "
              f"max {max(counts)})")


def _in_process(url: str) -> None:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = svamaster.main(["status", "--bus", url])
    if code != 0 or not out.getvalue().startswith(f"node 0x{NODE_ID:02X}"):
        raise SystemExit(f"svamaster status failed ({code}): {out.getvalue()}")


def _as_process(url: str, env: dict[str, str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "sva.cli.svamaster", "status", "--bus", url],
                          env=env, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise SystemExit(f"svamaster status failed ({proc.returncode}): {proc.stderr}")


if __name__ == "__main__":
    main()
