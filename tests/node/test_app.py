"""The SVA application on the device: loop accounting, OD publishing, EMCY, reset node."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator

import can
import pytest

from sva.config.schema import ActuatorConfig, DetectorParams
from sva.node.app import (
    EMCY_POSITION_SENSOR,
    OD_COMMAND,
    OD_LOOP,
    OD_REFUSAL,
    OD_ROTATIONAL,
    OD_STATE,
    ActuatorNode,
)
from sva.node.device import STATUS_SUBSTITUTED
from sva.node.od import default_eds_path
from sva.profile import Command, FaultKind, Refusal, State

_n = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"app-{next(_n)}"


@pytest.fixture
def bus(channel: str) -> Iterator[can.BusABC]:
    b = can.Bus(interface="virtual", channel=channel)
    yield b
    b.shutdown()


def test_overloaded_loop_counts_overruns_and_never_skips_a_step(bus: can.BusABC) -> None:
    # 1000x real time asks for a step every 10 us: every step overruns, none is skipped.
    node = ActuatorNode(bus, 0x20, default_eds_path(), speed=1000.0, max_lag=0.05)
    node.device.start()
    try:
        node.run(duration=0.3)
    finally:
        node.stop()
    st = node.stats
    assert st.steps > 50
    assert st.overruns >= st.steps - 1
    assert st.lag_resets >= 1
    assert node.actuator.t == pytest.approx(st.steps * node.actuator.dt)
    assert node.device.get_value(OD_LOOP, 1) == 10_000  # period in us


def test_publishes_snapshot_and_raises_emcy_on_substitution(bus: can.BusABC) -> None:
    cfg = ActuatorConfig(detector=DetectorParams(recovery_time=0.5))
    node = ActuatorNode(bus, 0x20, default_eds_path(), cfg, test_mode=True)
    node.device.start()
    try:
        a = node.actuator
        a.inject_fault("position", FaultKind.ZERO_VOLT)
        for _ in range(5):
            node._publish(a.step())
        assert node.device.get_value(OD_STATE, 0) == int(State.S4_CLOSED)
        assert EMCY_POSITION_SENSOR in node.device.active_errors
        assert node.device.get_value(OD_ROTATIONAL, 3) & STATUS_SUBSTITUTED
        assert node.device.get_value(OD_ROTATIONAL, 9) == pytest.approx(-30.0)
        a.clear_fault("position")
        for _ in range(80):
            node._publish(a.step())
        assert EMCY_POSITION_SENSOR not in node.device.active_errors
        assert not node.device.get_value(OD_ROTATIONAL, 3) & STATUS_SUBSTITUTED
    finally:
        node.stop()


def test_refused_command_veto_records_reason_and_changes_nothing(bus: can.BusABC) -> None:
    # The veto's own effects; that the store then keeps 0x2000 unchanged is the device's
    # all-or-nothing write path (tests/node/test_sdo.py) and is checked end to end over SDO
    # in tests/hil/test_bad_input.py.
    node = ActuatorNode(bus, 0x20, default_eds_path())
    node.device.start()
    try:
        assert node._veto(OD_COMMAND, 0, int(Command.CLOSE)) == 0x08000022
        assert node.device.get_value(OD_REFUSAL, 0) == int(Refusal.ALREADY_THERE)
        assert node.device.get_value(0x2004, 0) == int(Command.NONE)  # nothing accepted
        assert node.actuator.state == State.S4_CLOSED and node.actuator.transitions == []
        assert node._veto(OD_COMMAND, 0, int(Command.OPEN)) is None
        assert node.actuator.state == State.S10_OPENING
    finally:
        node.stop()


def test_reset_node_restarts_the_application(bus: can.BusABC) -> None:
    node = ActuatorNode(bus, 0x20, default_eds_path())
    node.device.start()
    try:
        node._veto(OD_COMMAND, 0, int(Command.OPEN))
        for _ in range(100):
            node.actuator.step()
        old = node.actuator
        node._on_reset_node()
        assert node.actuator is not old
        assert node.actuator.state == State.S4_CLOSED and node.actuator.t == 0.0
        assert node.device.get_value(OD_STATE, 0) == int(State.S4_CLOSED)
    finally:
        node.stop()


def test_settings_accepted_by_the_veto_reach_the_actuator(bus: can.BusABC) -> None:
    # (the SDO path itself is covered by tests/hil: bad-input table and saved settings)
    node = ActuatorNode(bus, 0x20, default_eds_path())
    node.device.start()
    try:
        assert node._veto(0x2300, 1, 1500) is None
        assert node.actuator.config.controller.max_speed_rpm == 1500.0
        assert node.actuator.config.controller.creep_speed_rpm <= 1500.0
        assert node._veto(0x2301, 2, 250) is None
        assert node.actuator.channels["position"].recovery_time == pytest.approx(0.25)
    finally:
        node.stop()


def test_a_publish_is_one_consistent_tpdo(bus: can.BusABC, channel: str) -> None:
    """TPDO2 maps the position status byte and the sensor flags: one publish, one frame."""
    master = can.Bus(interface="virtual", channel=channel)
    node = ActuatorNode(bus, 0x20, default_eds_path(), test_mode=True)
    operational = threading.Event()
    node.device.add_state_listener(
        lambda _old, new: operational.set() if new.name == "OPERATIONAL" else None)
    node.device.start()
    try:
        master.send(can.Message(arbitration_id=0x000, data=[0x01, 0x20], is_extended_id=False))
        assert operational.wait(3.0)
        a = node.actuator
        node._publish(a.step())
        while master.recv(0.05) is not None:  # drain boot-up and the first TPDOs
            pass
        a.inject_fault("position", FaultKind.ZERO_VOLT)
        for _ in range(4):
            a.step()
        assert node._publish(a.step())
        frames = []
        while (msg := master.recv(0.1)) is not None:
            if msg.arbitration_id == 0x2A0:
                frames.append(bytes(msg.data))
        assert len(frames) == 1
        status, flags = frames[0][2], frames[0][4]
        assert status & STATUS_SUBSTITUTED and flags & 0x08
    finally:
        node.stop()
        master.shutdown()


def test_a_failing_loop_raises_emcy_and_signals_failure(bus: can.BusABC) -> None:
    node = ActuatorNode(bus, 0x20, default_eds_path())
    node.device.start()

    def broken() -> None:
        raise ArithmeticError("boom")

    node.actuator.step = broken  # type: ignore[method-assign]
    try:
        node.run(duration=1.0)
        assert node.failed.is_set() and isinstance(node.error, ArithmeticError)
        assert 0x6000 in node.device.active_errors
    finally:
        node.stop()


def test_non_finite_fault_value_and_low_speed_limit(bus: can.BusABC) -> None:
    node = ActuatorNode(bus, 0x20, default_eds_path(), test_mode=True)
    node.device.start()
    try:
        assert node._veto(0x2101, 4, float("nan")) == 0x06090030
        assert node._veto(0x2300, 1, 500) is None  # within the EDS limits 100..3000
        assert node.actuator.config.controller.creep_speed_rpm == 500.0
        assert node._veto(0x2300, 1, 3000) is None
        assert node.actuator.config.controller.creep_speed_rpm == 900.0  # design value back
    finally:
        node.stop()


def _operational(node: ActuatorNode, master: can.BusABC) -> None:
    operational = threading.Event()
    node.device.add_state_listener(
        lambda _old, new: operational.set() if new.name == "OPERATIONAL" else None)
    master.send(can.Message(arbitration_id=0x000, data=[0x01, 0x20], is_extended_id=False))
    assert operational.wait(3.0)


def _rpdo_applied(node: ActuatorNode, before: int) -> None:
    deadline = time.monotonic() + 3.0
    while node.device.stats.frames_received <= before:  # the node's Notifier delivers it
        assert time.monotonic() < deadline
        time.sleep(0.001)


@pytest.mark.parametrize(("command", "target", "state", "applied"), [
    (Command.GOTO, 45.0, State.S10_OPENING, True),   # GOTO takes the frame's own target
    (Command.OPEN, 200.0, State.S4_CLOSED, False),   # target out of range: nothing applied
])
def test_rpdo_command_is_all_or_nothing(bus: can.BusABC, channel: str, command: Command,
                                        target: float, state: State, applied: bool) -> None:
    import struct

    master = can.Bus(interface="virtual", channel=channel)
    node = ActuatorNode(bus, 0x20, default_eds_path())
    node.device.start()
    try:
        _operational(node, master)
        before = node.device.stats.frames_received
        master.send(can.Message(arbitration_id=0x220, is_extended_id=False,
                                data=struct.pack("<Bf", int(command), target)))
        _rpdo_applied(node, before)
        assert node.actuator.state == state
        assert (node.actuator.target == target) is applied
        assert (node.device.get_value(0x2004, 0) == int(command)) is applied
    finally:
        node.stop()
        master.shutdown()


def test_corrupt_saved_settings_are_ignored_and_the_node_starts(bus: can.BusABC,
                                                               tmp_path) -> None:
    import json
    import struct

    params = tmp_path / "parameters.json"
    params.write_text(json.dumps({"format": "sva-node-parameters", "version": 1, "parameters": {
        "2300:01": "0000",  # 0 rpm: below the EDS LowLimit (100)
        "2300:02": struct.pack("<f", float("nan")).hex(),  # not a number
        "2301:02": struct.pack("<I", 1234).hex(),  # a valid one: kept
    }}))
    node = ActuatorNode(bus, 0x20, default_eds_path(), parameter_file=params)
    node.device.start()
    try:
        c = node.actuator.config
        assert c.controller.max_speed_rpm == 3000.0 and c.controller.eos_tolerance_deg == 0.3
        assert c.detector.recovery_time == pytest.approx(1.234)
        assert node.device.get_value(0x2300, 1) == 3000
    finally:
        node.stop()
