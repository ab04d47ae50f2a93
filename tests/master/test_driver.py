"""The test harness itself: the driver steps the node on the fake clock and stands still at
a hold point until it is released."""

from __future__ import annotations

from sva.master import SvaMaster
from sva.profile import Command, State, Sva

from .conftest import TIMEOUT, NodeDriver, node_state


def test_a_hold_freezes_the_node_until_released(operational: SvaMaster,
                                                driver: NodeDriver) -> None:
    opening = driver.hold_at(lambda n: node_state(n) == State.S10_OPENING)
    operational.command(Command.OPEN)
    opening.wait_reached()
    with driver.cond:
        steps, now = driver.steps, driver.clock()
    # SDO round trips take wall-clock time; the node does not move meanwhile
    first = float(operational.sdo_read(*Sva.POSITION.value.key))
    for _ in range(3):
        assert float(operational.sdo_read(*Sva.POSITION.value.key)) == first
    with driver.cond:
        assert (driver.steps, driver.clock()) == (steps, now)
    is_open = driver.hold_at(lambda n: node_state(n) == State.S5_OPEN)
    opening.release()
    assert operational.wait_for(State.S5_OPEN, TIMEOUT) == State.S5_OPEN
    is_open.wait_reached()
    # one control period of simulated time per step, whatever the wall clock did
    assert driver.steps > steps
    assert abs(driver.clock() - now - (driver.steps - steps) * driver.period) < 1e-6
    is_open.release()
