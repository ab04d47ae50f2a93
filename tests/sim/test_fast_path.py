"""The simulation's fast path gives what the full path gives: a status built when read is the
status the period ended with, whatever is done to the firmware after it."""

from __future__ import annotations

import math

import pytest

from sva.config.schema import ActuatorConfig
from sva.profile import Command
from sva.sim.actuator import Actuator


def test_advance_then_sample_equals_step_every_period() -> None:
    full, fast = Actuator(ActuatorConfig(seed=3)), Actuator(ActuatorConfig(seed=3))
    assert full.command(Command.OPEN) == fast.command(Command.OPEN)
    seen = 0
    for k in range(2500):  # an opening, a reversal, a closing
        if k == 900:
            assert full.command(Command.CLOSE) == fast.command(Command.CLOSE)
        sample = full.step()
        fast.advance()
        if k % 7 == 0:  # the fast one is read now and then only
            assert fast.sample == sample
            seen += 1
    assert seen > 300 and fast.sample == full.sample
    assert fast.strokes == full.strokes and len(full.strokes) == 2
    assert fast.transitions == full.transitions


def test_a_command_does_not_change_the_last_periods_status() -> None:
    eager, lazy = Actuator(ActuatorConfig(seed=4)), Actuator(ActuatorConfig(seed=4))
    for _ in range(50):
        eager.step()
        lazy.advance()
    before = eager.status  # built at the end of the period
    assert before.last_command == Command.NONE
    eager.command(Command.OPEN)
    lazy.command(Command.OPEN)  # the lazy status is built before the command applies
    assert lazy.status == before
    lazy.firmware.set_target(45.0)
    lazy.firmware.update_settings(max_speed_rpm=900.0)
    assert lazy.status == before
    eager.firmware.set_target(45.0)
    eager.firmware.update_settings(max_speed_rpm=900.0)
    eager.step()
    lazy.advance()
    assert lazy.status == eager.status and lazy.status.last_command == Command.OPEN


@pytest.mark.parametrize(("w", "n"), [(0.5, 5), (2.0, 31), (3.4, 201)])
def test_flat_line_probability_matches_scipys_normal(w: float, n: int) -> None:
    from scipy import integrate
    from scipy.stats import norm

    from sva.redundancy.residual import range_below_probability

    def density(x: float) -> float:
        return float(n * norm.pdf(x) * (norm.cdf(x + w) - norm.cdf(x)) ** (n - 1))

    # quad's default absolute tolerance (1.5e-8) is too coarse for these probabilities
    # (4e-8 at w = 3.4, n = 201): the reference needs a relative one
    ref = float(integrate.quad(density, -10.0, 10.0, limit=500, epsabs=0.0, epsrel=1e-13)[0])
    assert math.isclose(range_below_probability(w, n), ref, rel_tol=1e-12)
