"""How long a node takes to leave a failed CAN line, and a master to fail over, side by side.

    PYTHONPATH=src python scripts/bench_lines.py --runs 3 --windows 300 1000

For each supervision window (0x1F60 sub 3, ms) and each fault, ``--runs`` times: a fresh
ActuatorNode on two virtual lines (heartbeat 50 ms; a master heartbeat on both lines every
50 ms), line A failed once the power-on window is over, then

* ``switch``: wall time from the fault until the node is active on line B;
* ``failover``: wall time of the master's first SDO read after the fault (sent on dead line A,
  re-sent on B after the SDO timeout ``--sdo-timeout``).

Faults: ``silent`` (a dead line whose sends vanish, nothing arrives: found by the supervision
window), ``drop`` (a dead line whose sends fail: no acknowledge) and ``jam`` (a babbling node:
sends lose arbitration); the last two are found by the channel error counter (4 failed sends,
heartbeat every 50 ms).
Prints median / max per (window, fault) and the ratio of the medians to the first window.
Absolute times are noisy on a loaded machine; the ratios are what to compare.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import statistics
import threading
import time

import can

from sva.bus.lines import FaultyBus
from sva.master import SvaMaster
from sva.master.connection import MasterLines
from sva.node.app import ActuatorNode
from sva.node.lines import NodeLines
from sva.node.od import default_eds_path
from sva.profile import Cia301, Line, Sva
from sva.world import World

NODE_ID = 0x20
_numbers = itertools.count()


def _wait(condition: object, timeout: float) -> bool:
    event, end = threading.Event(), time.monotonic() + timeout
    while not condition():  # type: ignore[operator]
        if time.monotonic() > end:
            return False
        event.wait(0.002)
    return True


def one_run(window_ms: int, fault: str, sdo_timeout: float) -> tuple[float, float]:
    n = next(_numbers)
    channels = (f"bench-lines-{n}-A", f"bench-lines-{n}-B")
    line_a = FaultyBus(can.Bus(interface="virtual", channel=channels[0]),
                       send_fails=fault != "silent")
    node_lines = NodeLines([line_a, can.Bus(interface="virtual", channel=channels[1])])
    node = ActuatorNode(node_lines, NODE_ID, default_eds_path(), io=World(), speed=1.0)
    bus = MasterLines([can.Bus(interface="virtual", channel=c) for c in channels])
    node.start()
    master = SvaMaster(bus, NODE_ID, default_eds_path(), sdo_timeout=sdo_timeout).connect()
    try:
        bus.start_heartbeat(1, 0.05)
        master.sdo_write(Cia301.HEARTBEAT_PRODUCER.index, 0, 50)
        master.sdo_write(Cia301.EVALUATION_RESET_MS.index, Cia301.EVALUATION_RESET_MS.subindex,
                         window_ms)
        assert _wait(lambda: node_lines.selector.window == "supervise", 10.0)
        t0 = time.monotonic()
        line_a.fail("drop" if fault == "silent" else fault)
        assert _wait(lambda: node_lines.active == Line.B, 30.0), "no switch"
        switch = time.monotonic() - t0
        # The master is still on A (the node's 0x07F on B does not move it): time its failover.
        if bus.current == Line.A:
            t1 = time.monotonic()
            master.sdo_read(Sva.ACTIVE_LINE.index, Sva.ACTIVE_LINE.subindex)
            failover = time.monotonic() - t1
        else:  # pragma: no cover - the master switched on a failed send already
            failover = 0.0
        return switch, failover
    finally:
        master.close()
        node.stop()
        bus.shutdown()
        node_lines.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--windows", type=int, nargs="+", default=[300, 1000],
                        help="0x1F60 sub 3 values to compare, ms")
    parser.add_argument("--sdo-timeout", type=float, default=0.5)
    args = parser.parse_args()
    logging.disable(logging.WARNING)  # every run logs its switch and its failover
    base: dict[str, float] = {}
    print(f"{'window':>7} {'fault':6} {'switch med/max s':>17} {'ratio':>6} "
          f"{'failover med/max s':>19}")
    for window in args.windows:
        for fault in ("silent", "drop", "jam"):
            runs = [one_run(window, fault, args.sdo_timeout) for _ in range(args.runs)]
            switch = [r[0] for r in runs]
            failover = [r[1] for r in runs]
            med = statistics.median(switch)
            base.setdefault(fault, med)
            print(f"{window:>5}ms {fault:6} {med:8.3f}/{max(switch):7.3f} "
                  f"{med / base[fault]:6.2f} {statistics.median(failover):9.3f}/"
                  f"{max(failover):8.3f}", flush=True)


if __name__ == "__main__":
    main()
