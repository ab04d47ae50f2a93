"""The actuator's reaction to the loss of its master (0x2500), on a fake clock."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest

from canutil import FakeClock
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.profile import Command, EmcyCode, MasterLossReaction, MasterState, State, Sva
from sva.profile.objects import Obj
from sva.world import World

from .conftest import wait_until

NODE = 0x20
MASTER = 0x01
HB_TIME_MS = 2000  # the loss comes about 2 s into a 10 s opening stroke (about 20 deg)
@pytest.fixture
def master(bus_factory: Callable[[], can.BusABC]) -> can.BusABC:
    return bus_factory()


@pytest.fixture
def make_node(bus_factory: Callable[[], can.BusABC]
              ) -> Iterator[Callable[..., tuple[ActuatorNode, FakeClock]]]:
    made: list[ActuatorNode] = []

    def make(reaction: MasterLossReaction | None, *, configure: bool = True
             ) -> tuple[ActuatorNode, FakeClock]:
        clock = FakeClock()
        node = ActuatorNode(bus_factory(), NODE, default_eds_path(), io=World(), clock=clock)
        made.append(node)
        if configure:  # as saved with 0x1010: the power-on configuration
            node.device.set_value(*Sva.MASTER_NODE_ID.key, MASTER)
            node.device.set_value(*Sva.MASTER_HEARTBEAT_MS.key, HB_TIME_MS)
        if reaction is not None:
            node.device.set_value(*Sva.MASTER_LOSS_REACTION.key, int(reaction))
        node.device.start()
        return node, clock

    yield make
    for node in made:
        node.stop()  # (bus_factory shuts the buses down after, and fails on a leak)


def value(node: ActuatorNode, obj: Obj) -> Any:
    return node.device.get_value(obj.index, obj.subindex)


def step(node: ActuatorNode, clock: FakeClock) -> None:
    assert node.step(clock.advance(node.firmware.dt))


def heartbeat(master: can.BusABC, node: ActuatorNode, clock: FakeClock) -> None:
    """One master heartbeat, received (the fake clock stands still meanwhile)."""
    before = node.device.stats.frames_received
    master.send(can.Message(arbitration_id=0x700 + MASTER, data=[0x05], is_extended_id=False))
    consumer = node.device.heartbeat_consumer
    # Received means handed over: its receive time is the fake clock's now less the frame's
    # (real, small) age, no longer exactly now.
    # Handled means the consumer's callbacks ran too: the receive thread sets the producer's
    # state before it publishes "master alive" and clears the heartbeat EMCY, so the state
    # alone (already 0x05 from an earlier heartbeat) let a test read a half-handled frame.
    wait_until(lambda: node.device.stats.frames_received > before
               and consumer.remote_state(MASTER) == 0x05
               and value(node, Sva.MASTER_STATE) == MasterState.ALIVE
               and EmcyCode.HEARTBEAT not in node.device.active_errors)
    heard = consumer.last_heard(MASTER)
    assert heard is not None and 0.0 <= clock() - heard < 1.0


def open_until_master_lost(node: ActuatorNode, clock: FakeClock, master: can.BusABC
                           ) -> float:
    """Master alive, OPEN, then the master falls silent mid-stroke: the position at the loss."""
    heartbeat(master, node, clock)
    assert value(node, Sva.MASTER_STATE) == MasterState.ALIVE
    assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
    for _ in range(HB_TIME_MS // 10 + 10):
        step(node, clock)
        if value(node, Sva.MASTER_STATE) == MasterState.LOST:
            break
    assert value(node, Sva.MASTER_STATE) == MasterState.LOST
    assert node.firmware.state == State.S10_OPENING  # the reaction comes with the next period
    at_loss = node.firmware.feedback()
    assert 10.0 < at_loss < 40.0
    step(node, clock)
    return at_loss


def run_until(node: ActuatorNode, clock: FakeClock, state: State, seconds: float) -> None:
    for _ in range(round(seconds / node.firmware.dt)):
        step(node, clock)
        if node.firmware.state == state:
            return
    raise AssertionError(f"{state.name} not reached in {seconds} s: {node.firmware.state.name}")


def test_hold_stops_the_stroke_where_it_is(make_node, master: can.BusABC) -> None:
    node, clock = make_node(MasterLossReaction.HOLD)
    at_loss = open_until_master_lost(node, clock, master)
    assert node.firmware.state == State.S6_HOLDING
    assert value(node, Sva.STATE) == int(State.S6_HOLDING)
    assert value(node, Sva.LAST_COMMAND) == int(Command.HOLD)
    assert value(node, Sva.MASTER_REACTION_COMMAND) == int(Command.HOLD)
    error = node.device.active_errors[EmcyCode.HEARTBEAT]
    assert error.manufacturer[:2] == bytes([MASTER, 0x80 | MasterLossReaction.HOLD])
    for _ in range(300):  # 3 s later: still where it stopped
        step(node, clock)
    world: World = node.io  # type: ignore[assignment]
    assert node.firmware.state == State.S6_HOLDING
    assert abs(world.truth().position - at_loss) < 1.5


def test_none_carries_on(make_node, master: can.BusABC) -> None:
    node, clock = make_node(MasterLossReaction.NONE)
    open_until_master_lost(node, clock, master)
    assert node.firmware.state == State.S10_OPENING
    assert value(node, Sva.MASTER_REACTION_COMMAND) == int(Command.NONE)
    assert EmcyCode.HEARTBEAT in node.device.active_errors  # reported all the same
    run_until(node, clock, State.S5_OPEN, 15.0)
    assert node.firmware.feedback() > 85.0


def test_fail_safe_closes_with_the_drive(make_node, master: can.BusABC) -> None:
    node, clock = make_node(None)  # the default reaction
    assert value(node, Sva.MASTER_LOSS_REACTION) == MasterLossReaction.FAIL_SAFE
    open_until_master_lost(node, clock, master)
    assert node.firmware.state == State.S9_CLOSING
    assert value(node, Sva.MASTER_REACTION_COMMAND) == int(Command.CLOSE)
    run_until(node, clock, State.S4_CLOSED, 15.0)  # closed, the spring still preloaded
    assert node.firmware.feedback() < 2.0


def test_esd_does_esd(make_node, master: can.BusABC) -> None:
    node, clock = make_node(MasterLossReaction.ESD)
    open_until_master_lost(node, clock, master)
    assert node.firmware.state == State.S7_ESD
    assert value(node, Sva.MASTER_REACTION_COMMAND) == int(Command.ESD)
    run_until(node, clock, State.S8_SAFE, 10.0)  # the spring closed it; ESD latched
    assert node.firmware.feedback() < 2.0
    assert node.firmware.check_command(Command.OPEN) != 0


def test_fail_safe_in_a_fault_uses_the_spring(make_node, master: can.BusABC) -> None:
    """In S11 the drive cannot close under control (CLOSE refused: fault active): ESD."""
    node, clock = make_node(MasterLossReaction.FAIL_SAFE)
    heartbeat(master, node, clock)
    assert node._veto(*Sva.STROKE_TIMEOUT_S.key, 5) is None
    assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
    heartbeat(master, node, clock)
    for _ in range(3):  # keep the master alive through the stroke's timeout (5 s)
        for _ in range(190):
            step(node, clock)
        heartbeat(master, node, clock)
    assert node.firmware.state == State.S11_FAULT
    assert node.firmware.feedback() > 20.0
    run_until(node, clock, State.S7_ESD, HB_TIME_MS / 1000 + 0.1)
    assert value(node, Sva.MASTER_REACTION_COMMAND) == int(Command.ESD)
    run_until(node, clock, State.S8_SAFE, 10.0)


def test_master_back_resets_the_emcy_and_commands_are_the_masters_again(
        make_node, master: can.BusABC) -> None:
    node, clock = make_node(MasterLossReaction.HOLD)
    open_until_master_lost(node, clock, master)
    heartbeat(master, node, clock)
    assert value(node, Sva.MASTER_STATE) == MasterState.ALIVE
    assert EmcyCode.HEARTBEAT not in node.device.active_errors
    for _ in range(50):  # no automatic resumption
        step(node, clock)
    assert node.firmware.state == State.S6_HOLDING
    assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
    assert node.firmware.state == State.S10_OPENING


def test_a_master_that_never_appears_triggers_the_reaction(make_node) -> None:
    node, clock = make_node(MasterLossReaction.ESD)
    assert value(node, Sva.MASTER_STATE) == MasterState.WAITING
    assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
    run_until(node, clock, State.S7_ESD, HB_TIME_MS / 1000 + 0.1)
    assert value(node, Sva.MASTER_LOSSES) == 1


def test_without_a_master_consumer_nothing_happens(make_node) -> None:
    """The default (no master configured): the demo and the HIL tests, which run without a
    master heartbeat, see no reaction however long the stroke."""
    node, clock = make_node(None, configure=False)
    assert value(node, Sva.MASTER_STATE) == MasterState.NOT_MONITORED
    assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
    run_until(node, clock, State.S5_OPEN, 15.0)
    assert value(node, Sva.MASTER_LOSSES) == 0
    assert node.device.active_errors == {}
