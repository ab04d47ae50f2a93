"""A plain canopen master in its own process, for the cross-process HIL test.

    python tests/hil/canopen_client.py --bus ws://127.0.0.1:PORT/ open
    python tests/hil/canopen_client.py --bus ws://127.0.0.1:PORT/ close

It opens the bus with :func:`sva.bus.open_bus` (the hub client), and does the rest with
``canopen.Network`` + ``canopen.RemoteNode`` only: NMT start, the PDO configuration read from
the node, the command written to 0x2000 by SDO, then waits for the end state on TPDO2 and
prints one JSON line: the states seen, the final state and the position from TPDO1.
Exit status 0 on success, 1 on a timeout or an SDO abort.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

import canopen
from canopen.sdo.exceptions import SdoAbortedError

from sva.bus import open_bus

EDS = Path(__file__).resolve().parents[2] / "eds" / "sva.eds"
COMMANDS = {"open": (1, 5), "close": (2, 4)}  # word -> (0x2000 value, end state)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--bus", required=True)
    parser.add_argument("--node-id", type=lambda s: int(s, 0), default=0x20)
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("command", choices=sorted(COMMANDS))
    args = parser.parse_args()
    code, end_state = COMMANDS[args.command]

    bus = open_bus(args.bus)
    network = canopen.Network(bus)
    network.connect()
    try:
        node = canopen.RemoteNode(args.node_id, canopen.import_od(str(EDS), args.node_id))
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 5.0
        node.tpdo.read()
        cond = threading.Condition()
        states: list[int] = []
        positions: list[float] = []

        def on_tpdo1(m: canopen.pdo.PdoMap) -> None:
            with cond:
                positions.append(float(m[0].raw))
                cond.notify_all()

        def on_tpdo2(m: canopen.pdo.PdoMap) -> None:
            with cond:
                if not states or states[-1] != m[0].raw:
                    states.append(int(m[0].raw))
                cond.notify_all()

        node.tpdo[1].add_callback(on_tpdo1)
        node.tpdo[2].add_callback(on_tpdo2)
        node.nmt.state = "OPERATIONAL"
        with cond:
            if not cond.wait_for(lambda: bool(states), args.timeout):
                print(json.dumps({"error": "no TPDO2 after NMT start"}), flush=True)
                return 1
            mark = len(states)
        try:
            node.sdo[0x2000].raw = code
        except SdoAbortedError as exc:
            refusal = node.sdo[0x2003].raw
            print(json.dumps({"error": f"refused 0x{exc.code:08X}", "refusal": refusal}))
            return 1
        with cond:
            ok = cond.wait_for(lambda: end_state in states[mark:], args.timeout)
            count = len(positions)
            # one more TPDO1 after the end state, so the position is the final one
            ok = ok and cond.wait_for(lambda: len(positions) > count, args.timeout)
            result = {
                "command": args.command,
                "states": states[mark - 1 :],
                "state": states[-1],
                "position": positions[-1] if positions else None,
                "ok": ok,
            }
        print(json.dumps(result), flush=True)
        return 0 if ok else 1
    finally:
        network.disconnect()
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
