"""Tracking a wearing pump and detecting a sudden leak (issue 11): the world's plant changes
between strokes while the firmware runs on; the truth per stroke is the plant's own leakage
over the stroke (``StrokeRecord.eta_true_rated``)."""

from __future__ import annotations

import dataclasses

import pytest

from sva.config.schema import ActuatorConfig, EstimatorParams
from sva.plant.model import PlantModel
from sva.profile import Command, State, WearFlags
from sva.sim.actuator import Actuator, StrokeRecord

DWELL_S = 3.0


def _set_eta(a: Actuator, eta_ref: float) -> None:
    """Swap the plant's model for one with another pump; the plant's state (world.plant)
    stays: the valve, the oil and the spring are where they were."""
    plant = a.config.plant
    a.world.model = PlantModel(dataclasses.replace(
        plant, pump=dataclasses.replace(plant.pump, eta_ref=eta_ref)))


def _stroke(a: Actuator, cmd: Command, state: State) -> None:
    assert a.command(cmd) == 0
    while a.state == state:
        a.step()
    for _ in range(round(DWELL_S / a.dt)):
        a.step()


def _cycles(a: Actuator, etas: list[float]) -> list[StrokeRecord]:
    for eta in etas:
        _set_eta(a, eta)
        _stroke(a, Command.OPEN, State.S10_OPENING)
        _stroke(a, Command.CLOSE, State.S9_CLOSING)
    return a.strokes


def _rel_err(r: StrokeRecord) -> float:
    return abs(r.eta_estimate - r.eta_true_rated) / r.eta_true_rated


def test_a_wear_ramp_of_half_a_point_per_cycle_is_followed_within_1_percent() -> None:
    # The stated wear rate sets the filters' process noise (sva.twin.wear). Seats off, as in
    # the paper's scenarios: with seats, the plant's leakage grows with the seat friction's
    # pressure in the last windows of a stroke and the twin's lumped leakage does not, which
    # a filter this responsive turns into a stroke-end estimate 1-2 % low (docs/design.md).
    base = ActuatorConfig()
    plant = dataclasses.replace(base.plant, load=dataclasses.replace(base.plant.load,
                                                                       seat_factor=0.0))
    cfg = ActuatorConfig(seed=21, plant=plant,
                         estimator=EstimatorParams(eta_wear_per_stroke=0.005))
    a = Actuator(cfg)
    for _ in range(round(2.0 / a.dt)):
        a.step()
    etas = [0.877 - 0.005 * k for k in range(20)]
    strokes = _cycles(a, etas)
    opens = [r for r in strokes if r.kind == "open"]
    closes = [r for r in strokes if r.kind == "close"]
    assert len(opens) == len(closes) == 20
    assert opens[-1].eta_true_rated < opens[0].eta_true_rated - 0.09  # the pump did wear
    errors = [_rel_err(r) for r in opens[1:] + closes[1:]]
    assert max(errors) < 0.01
    fw = a.firmware
    assert fw.est_open.steps == fw.est_close.steps == 0  # wear is not a step
    # the trend a maintenance engineer reads: per 100 strokes (50 cycles)
    st = a.status
    true_open = 50.0 * (opens[-1].eta_true_rated - opens[-11].eta_true_rated) / 10.0
    true_close = 50.0 * (closes[-1].eta_true_rated - closes[-11].eta_true_rated) / 10.0
    assert st.eta_open_trend == pytest.approx(true_open, rel=0.2)
    assert st.eta_close_trend == pytest.approx(true_close, rel=0.2)
    assert st.strokes == 40 and st.wear_flags == 0


def test_a_five_point_step_is_flagged_and_the_filter_reconverges() -> None:
    cfg = ActuatorConfig(seed=22)  # the default (slow) wear rate: a step is not wear
    a = Actuator(cfg)
    for _ in range(round(2.0 / a.dt)):
        a.step()
    _cycles(a, [0.877] * 3)
    fw = a.firmware
    assert fw.est_open.steps == fw.est_close.steps == 0
    n_before = len(a.strokes)
    flagged_at: int | None = None
    _set_eta(a, 0.827)  # a sudden leak: 5 points
    for _ in range(4):
        for cmd, state in ((Command.OPEN, State.S10_OPENING), (Command.CLOSE, State.S9_CLOSING)):
            _stroke(a, cmd, state)
            if flagged_at is None and a.status.wear_flags:
                flagged_at = len(a.strokes) - n_before
                assert a.status.wear_flags & WearFlags.OPEN_STEP
    assert flagged_at == 1  # during the first opening stroke after the leak
    assert fw.est_open.steps == 1 and fw.est_open.last_step < -0.03
    after = [r for r in a.strokes[n_before:] if r.kind == "open"]
    assert all(_rel_err(r) < 0.01 for r in after[1:])  # re-converged from the next stroke on
    assert a.status.open_steps == 1 and not a.status.wear_flags & WearFlags.OPEN_STEP
