"""How long LSS Fastscan takes, and how often it finds the right node, with running actuators.

    PYTHONPATH=src python scripts/bench_lss.py --nodes 2 --runs 5 --timeout 0.25

Starts ``--nodes`` unconfigured ActuatorNodes (serial numbers 0x10, 0x11, ...; loops running
at ``--speed``) on one python-can virtual bus and runs Fastscan ``--runs`` times with each of
two masters: canopen's ``LssMaster.fast_scan`` and ``sva.master.lss.LssTool.fastscan``. A
run is right when it returns the lowest address; the found node is released again (no
node-ID is given), so every run sees the same nodes. Prints one line per master: runs right,
wall time median / max.
"""

from __future__ import annotations

import argparse
import statistics
import time

import can

from sva.master.lss import LssAddress, LssTool
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.profile.lss import UNCONFIGURED
from sva.world import World


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nodes", type=int, default=2)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--timeout", type=float, default=0.25, help="LSS response timeout")
    parser.add_argument("--speed", type=float, default=20.0)
    args = parser.parse_args()
    channel = "bench-lss"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(args.nodes + 1)]
    nodes = [ActuatorNode(bus, UNCONFIGURED, default_eds_path(), io=World(), speed=args.speed,
                          serial_number=0x10 + i) for i, bus in enumerate(buses[1:])]
    for node in nodes:
        node.start()
    try:
        with LssTool(buses[0], response_timeout=args.timeout) as tool:
            vendor, product, revision = (int(v) for v in tool_identity(nodes[0]))
            lowest = LssAddress(vendor, product, revision, 0x10)
            scans = {
                "canopen LssMaster.fast_scan": lambda: _canopen(tool),
                "sva LssTool.fastscan       ": tool.fastscan,
            }
            for name, scan in scans.items():
                times, right = [], 0
                for _ in range(args.runs):
                    t0 = time.monotonic()
                    found = scan()
                    times.append(time.monotonic() - t0)
                    right += found == lowest
                    tool.release()
                print(f"{name}: {right}/{args.runs} right, {args.nodes} node(s), timeout "
                      f"{args.timeout:g} s, median {statistics.median(times):.2f} s, "
                      f"max {max(times):.2f} s", flush=True)
    finally:
        for node in nodes:
            node.stop()
        for bus in buses:
            bus.shutdown()


def tool_identity(node: ActuatorNode) -> tuple[int, int, int]:
    from sva.profile import Cia301

    dev = node.device
    return tuple(int(dev.get_value(o.index, o.subindex)) for o in  # type: ignore[return-value]
                 (Cia301.VENDOR_ID, Cia301.PRODUCT_CODE, Cia301.REVISION))


def _canopen(tool: LssTool) -> LssAddress | None:
    ok, address = tool.lss.fast_scan()
    return LssAddress(*address) if ok and address else None


if __name__ == "__main__":
    main()
