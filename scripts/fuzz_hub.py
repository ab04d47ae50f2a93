#!/usr/bin/env python3
"""Long fuzz run of the CAN hub's client protocol (the suite runs a short one).

    PYTHONPATH=src python scripts/fuzz_hub.py --messages 200000 --seed 1

Starts a hub in this process on 127.0.0.1, then the fuzzer of tests/bus/hubfuzz.py: random
messages and mutations of valid ones (binary and JSON forms, events, broken WebSocket
framing) from one client, two observers (one per protocol) and a well-behaved client sending
numbered markers. Prints the figures per chunk and the problems found; exit status 1 if any
(a hub thread died, an invalid frame was relayed, a marker was lost, the hub stopped serving).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from bus.hubfuzz import run_fuzz
from sva.bus import Hub


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--messages", type=int, default=100_000, help="fuzz messages in all")
    parser.add_argument("--seed", type=int, default=1, help="seed of the first chunk")
    parser.add_argument("--chunk", type=int, default=10_000,
                        help="messages per chunk (each chunk: seed+i, fresh observers)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the hub's per-client warnings are expected
    problems: list[str] = []
    totals = {"bad_messages": 0, "protocol_violations": 0, "frames_in": 0, "connections": 0}
    relayed = 0
    started = time.monotonic()
    with Hub(close_timeout=0.2) as hub:
        done, i = 0, 0
        while done < args.messages:
            n = min(args.chunk, args.messages - done)
            before = hub.stats
            report = run_fuzz(hub, args.seed + i, n)
            print(report.summary(), flush=True)
            after = hub.stats
            for key in totals:
                totals[key] += getattr(after, key) - getattr(before, key)
            relayed += report.relayed
            problems += [f"seed {args.seed + i}: {p}" for p in report.problems]
            done += n
            i += 1
        alive = hub.running
    elapsed = time.monotonic() - started
    print(
        f"total: {args.messages} messages, seeds {args.seed}..{args.seed + i - 1}, "
        f"{elapsed:.1f} s ({args.messages / elapsed:.0f} messages/s); refused "
        f"{totals['bad_messages']}, connections cut for framing {totals['protocol_violations']}, "
        f"frames accepted {totals['frames_in']}, connections {totals['connections']}, "
        f"frames relayed to observers {relayed}; hub running at the end: {alive}; "
        f"problems: {len(problems)}"
    )
    for problem in problems[:50]:
        print("PROBLEM", problem)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
