"""The plant's held-still fast path (a piston held by the valve block, the force of its trapped
oil memoised) gives what the full step gives, number for number."""

from __future__ import annotations

import pytest

from sva.config.schema import RPM, LoadParams, PlantParams
from sva.plant import model
from sva.plant.model import PlantInput, PlantModel, PlantState, step

HOLD = PlantInput()  # blocking closed, spring held, powered: the fast path's input
OPEN = PlantInput(omega_cmd=3000 * RPM, blocking_open=True)


def schedule() -> list[PlantInput]:
    """Held, a stroke that stops mid-travel (pressure left trapped), held again for long
    enough that friction ageing matters, then a second stroke and a final hold."""
    return [HOLD] * 200 + [OPEN] * 300 + [HOLD] * 400 + [OPEN] * 150 + [HOLD] * 300


def run(m: PlantModel, s: PlantState, dt: float = 0.005) -> list[PlantState]:
    states = []
    for u in schedule():
        s = step(s, u, m, dt)
        states.append(s)
    return states


@pytest.mark.parametrize("load", [LoadParams(), LoadParams(seat_factor=0.0)])
def test_fast_path_equals_the_full_step(load: LoadParams, monkeypatch: pytest.MonkeyPatch
                                        ) -> None:
    params = PlantParams(load=load)
    fast = run(PlantModel(params), PlantModel(params).initial_state(10.0))
    monkeypatch.setattr(model, "_held", lambda *args: None)  # every step takes the full path
    full = run(PlantModel(params), PlantModel(params).initial_state(10.0))
    assert fast == full  # every field of every state, exactly
    assert fast[499].x > fast[0].x  # the stroke moved the piston
    assert fast[-1].rest > 1.0 and fast[-1].v == 0.0  # and the last hold held it


def test_trapped_pressure_that_breaks_friction_leaves_the_fast_path() -> None:
    """A held piston whose trapped pressure exceeds the static friction moves (the memo is
    not a shortcut to "stays still")."""
    m = PlantModel(PlantParams())
    s = m.initial_state(45.0, dp=200e5)  # 200 bar across the piston
    nxt = step(s, HOLD, m, 0.005)
    assert nxt.v > 0.0 and nxt.x > s.x
    # the same oil at rest with no pressure difference stays put, via the memo, twice
    s0 = m.initial_state(45.0)
    a = step(s0, HOLD, m, 0.005)
    b = step(a, HOLD, m, 0.005)
    assert a.x == b.x == s0.x and b.rest == pytest.approx(s0.rest + 0.010)
