"""Firmware.status is built positionally (sva.firmware.firmware._build_status, the tuple's own
constructor): every field must hold the value of its own source, by name, in every kind of
period (rest, strokes, a sensor substituted by the twin)."""

from __future__ import annotations

import pytest

from sva.config.schema import RPM
from sva.firmware.status import Status
from sva.profile import Command, EstimatorFlags, FaultKind, SensorId
from sva.sim.actuator import Actuator


def _check(a: Actuator) -> None:
    fw = a.firmware
    s = fw.status
    assert s is not None and type(s) is Status and len(s) == len(Status._fields)
    r = fw.readings
    assert r is not None
    pos_ch, tq_ch = fw.channels["position"], fw.channels["torque"]
    eo, ec, ef = fw.est_open, fw.est_close, fw.est_friction
    flags = (EstimatorFlags.OPEN_FROZEN if eo.filter.frozen else 0) \
        | (EstimatorFlags.CLOSE_FROZEN if ec.filter.frozen else 0) \
        | (EstimatorFlags.FRICTION_FROZEN if ef.filter.frozen else 0)
    expected = {
        "t": r.t, "state": fw.fsm.state, "last_refusal": fw.last_refusal,
        "last_command": fw.last_command, "target": fw.target,
        "position": pos_ch.value, "position_source": pos_ch.source,
        "position_sensor": r.position, "position_twin": fw.twin.angle_deg,
        "torque_source": tq_ch.source, "torque_sensor": r.torque,
        "torque_twin": fw.published_twin_torque,
        "p_a": r.p_a, "p_b": r.p_b, "p_spring": r.p_spring, "p_comp": r.p_comp,
        "oil_temperature": r.oil_temperature, "motor_speed_rpm": r.motor_speed / RPM,
        "motor_current": r.motor_current, "eta_open": eo.eta, "eta_open_var": eo.variance,
        "eta_close": ec.eta, "eta_close_var": ec.variance, "coulomb": ef.coulomb,
        "coulomb_var": float(ef.filter.variance[0]), "process_torque": ef.process_torque,
        "process_torque_var": float(ef.filter.variance[1]), "estimator_flags": int(flags),
        "position_flags": pos_ch.flags(), "torque_flags": tq_ch.flags(),
        **fw.wear.status_fields(eo, ec, ef)}
    got = s._asdict()
    assert set(expected) | {"torque"} == set(Status._fields)
    for name, value in expected.items():
        assert got[name] == value, name
        assert type(got[name]) is type(value), name  # (an enum stays an enum, an int an int)


@pytest.mark.parametrize("fault", [None, FaultKind.ZERO_VOLT])
def test_every_status_field_is_its_source(fault: FaultKind | None) -> None:
    a = Actuator()
    checked = set()
    for k in range(2400):  # 24 s: rest, an opening, rest, a closing
        if k == 100:
            assert not a.command(Command.OPEN)
        if k == 1200:
            assert not a.command(Command.CLOSE)
        if fault is not None and k == 600:
            a.inject_fault(SensorId.POSITION, fault)
        a.advance()
        if k % 7 == 0:
            _check(a)
            checked.add((a.state, a.firmware.channels["position"].faulty))
    # the periods checked: rest and both strokes, and (with the fault) the twin substituted
    assert len({st for st, _ in checked}) >= 3
    assert any(faulty for _, faulty in checked) == (fault is not None)
