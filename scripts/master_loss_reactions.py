#!/usr/bin/env python3
"""What each reaction to a master loss does to an opening stroke (fake clock, simulated world).

    PYTHONPATH=src .venv/bin/python scripts/master_loss_reactions.py [--time-ms 2000]

The node is configured with a master (0x2500 sub 1 = 1, sub 2 = the time) that never appears:
armed from power-on, it counts as lost after the time, in the middle of an OPEN stroke
(about 10 s from closed to open). Per reaction: the time and position at the loss, the state
the next period's reaction leads to, and where the valve ends (true position of the world).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from sva.node.app import ActuatorNode  # noqa: E402
from sva.node.od import default_eds_path  # noqa: E402
from sva.profile import Command, MasterLossReaction, MasterState, State, Sva  # noqa: E402
from sva.world import World  # noqa: E402

_END_STATES = (State.S4_CLOSED, State.S5_OPEN, State.S8_SAFE)
_channels = itertools.count()


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def run(reaction: MasterLossReaction, time_ms: int, hold_watch: float = 5.0) -> str:
    bus = can.Bus(interface="virtual", channel=f"master-loss-{next(_channels)}")
    clock = _Clock()
    world = World()
    node = ActuatorNode(bus, 0x20, default_eds_path(), io=world, clock=clock)
    dev = node.device
    try:
        dev.set_value(*Sva.MASTER_NODE_ID.key, 1)
        dev.set_value(*Sva.MASTER_HEARTBEAT_MS.key, time_ms)
        dev.set_value(*Sva.MASTER_LOSS_REACTION.key, int(reaction))
        dev.start()
        if node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is not None:
            raise RuntimeError("OPEN refused")
        lost: tuple[float, float] | None = None
        reacted: State | None = None
        for _ in range(round((time_ms / 1000 + 20.0) / node.firmware.dt)):
            clock.now += node.firmware.dt
            if not node.step(clock.now):
                raise RuntimeError(f"loop failed: {node.error}")
            if lost is None:
                if dev.get_value(*Sva.MASTER_STATE.key) == MasterState.LOST:
                    lost = (clock.now, node.firmware.feedback())
                continue
            reacted = reacted or node.firmware.state
            if node.firmware.state in _END_STATES or (
                    reaction == MasterLossReaction.HOLD and clock.now > lost[0] + hold_watch):
                break
        if lost is None or reacted is None:
            return f"{reaction.name:9s} master never counted as lost"
        applied = Command(int(dev.get_value(*Sva.MASTER_REACTION_COMMAND.key)))
        end = node.firmware.state.name
        return (f"{reaction.name:9s} lost at {lost[0]:5.2f} s ({lost[1]:5.1f} deg), "
                f"command {applied.name:5s} -> {reacted.name:12s} end {end:11s}"
                f" at {clock.now:5.2f} s, {world.truth().position:5.1f} deg")
    finally:
        node.stop()
        bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-ms", type=int, default=2000, help="master heartbeat time")
    args = parser.parse_args(argv)
    for reaction in MasterLossReaction:
        print(run(reaction, args.time_ms))
    return 0


if __name__ == "__main__":
    sys.exit(main())
