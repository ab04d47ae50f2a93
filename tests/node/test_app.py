"""The SVA application on the device: loop accounting, OD publishing, EMCY, reset node."""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

from canutil import FakeClock
from sva.config.schema import ActuatorConfig, DetectorParams
from sva.node.app import ActuatorNode
from sva.node.device import STATUS_SUBSTITUTED
from sva.node.od import default_eds_path
from sva.profile import Command, EmcyCode, FaultKind, Refusal, State, Sva
from sva.profile.objects import Obj
from sva.world import World

_n = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"app-{next(_n)}"


@pytest.fixture
def bus(channel: str) -> Iterator[can.BusABC]:
    b = can.Bus(interface="virtual", channel=channel)
    yield b
    b.shutdown()


def make(bus: can.BusABC, config: ActuatorConfig | None = None, **kwargs: Any) -> ActuatorNode:
    """A node whose I/O is a simulated world built from the same configuration."""
    return ActuatorNode(bus, 0x20, default_eds_path(), config, io=World(config), **kwargs)


def value(node: ActuatorNode, obj: Obj) -> Any:
    return node.device.get_value(obj.index, obj.subindex)


def steps(node: ActuatorNode, clock: FakeClock, n: int) -> None:
    for _ in range(n):
        assert node.step(clock.advance(node.firmware.dt))


def test_overloaded_loop_counts_overruns_and_never_skips_a_step(bus: can.BusABC) -> None:
    # 1000x real time asks for a step every 10 us: every step overruns, none is skipped.
    node = make(bus, speed=1000.0, max_lag=0.05)
    node.device.start()
    try:
        node.run(duration=0.3)
    finally:
        node.stop()
    st = node.stats
    assert st.steps > 50
    assert st.overruns >= st.steps - 1
    assert st.lag_resets >= 1
    assert node.io.t == pytest.approx(st.steps * node.firmware.dt)  # type: ignore[attr-defined]
    assert value(node, Sva.LOOP_PERIOD_US) == 10_000


def test_publishes_snapshot_and_raises_emcy_on_substitution(bus: can.BusABC) -> None:
    cfg = ActuatorConfig(detector=DetectorParams(recovery_time=0.5))
    clock = FakeClock()
    node = make(bus, cfg, test_mode=True, clock=clock)
    world: World = node.io  # type: ignore[assignment]
    node.device.start()
    try:
        world.inject_fault("position", FaultKind.ZERO_VOLT)
        steps(node, clock, 5)
        assert value(node, Sva.STATE) == int(State.S4_CLOSED)
        assert EmcyCode.POSITION_SENSOR in node.device.active_errors
        assert value(node, Sva.POSITION.status) & STATUS_SUBSTITUTED
        assert value(node, Sva.POSITION_SENSOR.value) == pytest.approx(-30.0)
        assert value(node, Sva.POSITION_FLAGS) & 0x10  # INJECTED, from the world in test mode
        world.clear_fault("position")
        steps(node, clock, 150)  # 0.5 s of evidence once the detectors vouch again
        assert EmcyCode.POSITION_SENSOR not in node.device.active_errors
        assert not value(node, Sva.POSITION.status) & STATUS_SUBSTITUTED
        assert not value(node, Sva.POSITION_FLAGS) & 0x10
    finally:
        node.stop()


def test_an_emcy_is_logged_once(bus: can.BusABC, caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    node = make(bus, test_mode=True, clock=clock)
    world: World = node.io  # type: ignore[assignment]
    node.device.start()
    try:
        with caplog.at_level(logging.DEBUG, logger="sva"):
            world.inject_fault("position", FaultKind.ZERO_VOLT)
            steps(node, clock, 5)
        assert EmcyCode.POSITION_SENSOR in node.device.active_errors
        code = f"0x{int(EmcyCode.POSITION_SENSOR):04X}"
        lines = [r for r in caplog.records if r.levelno >= logging.WARNING
                 and "EMCY" in r.getMessage() and code in r.getMessage()]
        assert len(lines) == 1, [r.getMessage() for r in lines]
    finally:
        node.stop()


def test_refused_command_veto_records_reason_and_changes_nothing(bus: can.BusABC) -> None:
    # The veto's own effects; that the store then keeps 0x2000 unchanged is the device's
    # all-or-nothing write path (tests/node/test_sdo.py) and is checked end to end over SDO
    # in tests/hil/test_bad_input.py.
    node = make(bus)
    node.device.start()
    try:
        assert node._veto(*Sva.COMMAND.key, int(Command.CLOSE)) == 0x08000022
        assert value(node, Sva.REFUSAL) == int(Refusal.ALREADY_THERE)
        assert value(node, Sva.LAST_COMMAND) == int(Command.NONE)  # nothing accepted
        assert node.firmware.state == State.S4_CLOSED and node.firmware.fsm.history == []
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
        assert node.firmware.state == State.S10_OPENING
    finally:
        node.stop()


def test_reset_node_mid_stroke_restarts_the_firmware_not_the_valve(
        bus: can.BusABC, channel: str) -> None:
    """NMT reset node (a real frame) in mid-stroke: the firmware reboots and finds the valve
    where it is; the reported position stays continuous and the state says HOLDING."""
    master = can.Bus(interface="virtual", channel=channel)
    clock = FakeClock()
    node = make(bus, clock=clock)
    world: World = node.io  # type: ignore[assignment]
    node.device.start()
    try:
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
        while node.firmware.feedback() < 45.0:
            steps(node, clock, 1)
        before = float(value(node, Sva.POSITION.value))
        old = node.firmware
        while master.recv(0) is not None:  # drain
            pass
        master.send(can.Message(arbitration_id=0x000, data=[0x81, 0x20], is_extended_id=False))
        boot = master.recv(3.0)
        while boot is not None and boot.arbitration_id != 0x720:
            boot = master.recv(3.0)
        assert boot is not None and bytes(boot.data) == b"\x00"  # boot-up after the reset
        assert node.firmware is not old
        after = float(value(node, Sva.POSITION.value))
        noise = 6 * world.config.sensors.position.noise_std + 0.01
        assert after == pytest.approx(before, abs=noise)  # no jump to 0 deg
        assert node.firmware.state == State.S6_HOLDING
        assert value(node, Sva.STATE) == int(State.S6_HOLDING)
        steps(node, clock, 200)  # 2 s later the valve has stopped where it was
        true = world.truth().position
        assert abs(true - before) < 1.5 and node.firmware.state == State.S6_HOLDING
        assert abs(float(value(node, Sva.POSITION.value)) - true) < noise
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None  # and can go on
    finally:
        node.stop()
        master.shutdown()


def test_settings_accepted_by_the_veto_reach_the_actuator(bus: can.BusABC) -> None:
    # (the SDO path itself is covered by tests/hil: bad-input table and saved settings)
    node = make(bus)
    node.device.start()
    try:
        assert node._veto(*Sva.MAX_SPEED_RPM.key, 1500) is None
        assert node.firmware.config.controller.max_speed_rpm == 1500.0
        assert node.firmware.config.controller.creep_speed_rpm <= 1500.0
        assert node._veto(*Sva.RECOVERY_TIME_MS.key, 250) is None
        assert node.firmware.channels["position"].recovery_time == pytest.approx(0.25)
    finally:
        node.stop()


def test_a_publish_is_one_consistent_tpdo(bus: can.BusABC, channel: str) -> None:
    """TPDO2 maps the position status byte and the sensor flags: one publish, one frame."""
    master = can.Bus(interface="virtual", channel=channel)
    clock = FakeClock()
    node = make(bus, test_mode=True, clock=clock)
    world: World = node.io  # type: ignore[assignment]
    operational = threading.Event()
    node.device.add_state_listener(
        lambda _old, new: operational.set() if new.name == "OPERATIONAL" else None)
    node.device.start()
    try:
        master.send(can.Message(arbitration_id=0x000, data=[0x01, 0x20], is_extended_id=False))
        assert operational.wait(3.0)
        steps(node, clock, 1)
        while master.recv(0.05) is not None:  # drain boot-up and the first TPDOs
            pass
        world.inject_fault("position", FaultKind.ZERO_VOLT)
        node.publish_period = 1.0  # no publish while the fault is debounced
        steps(node, clock, 4)
        while master.recv(0.05) is not None:
            pass
        node.publish_period = 0.01
        node._next_publish = clock.now  # the next step publishes once
        steps(node, clock, 1)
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
    node = make(bus)
    node.device.start()

    def broken(*_args: object) -> None:
        raise ArithmeticError("boom")

    node.firmware.step = broken  # type: ignore[method-assign,assignment]
    try:
        node.run(duration=1.0)
        assert node.failed.is_set() and isinstance(node.error, ArithmeticError)
        assert EmcyCode.DEVICE_SOFTWARE in node.device.active_errors
    finally:
        node.stop()


def test_non_finite_fault_value_and_low_speed_limit(bus: can.BusABC) -> None:
    node = make(bus, test_mode=True)
    node.device.start()
    try:
        assert node._veto(*Sva.FAULT_VALUE.key, float("nan")) == 0x06090030
        assert node._veto(*Sva.MAX_SPEED_RPM.key, 500) is None  # within the EDS limits
        assert node.firmware.config.controller.creep_speed_rpm == 500.0
        assert node._veto(*Sva.MAX_SPEED_RPM.key, 3000) is None
        assert node.firmware.config.controller.creep_speed_rpm == 900.0  # design value back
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
    node = make(bus)
    node.device.start()
    try:
        _operational(node, master)
        before = node.device.stats.frames_received
        master.send(can.Message(arbitration_id=0x220, is_extended_id=False,
                                data=struct.pack("<Bf", int(command), target)))
        _rpdo_applied(node, before)
        assert node.firmware.state == state
        assert (node.firmware.target == target) is applied
        assert (value(node, Sva.LAST_COMMAND) == int(command)) is applied
    finally:
        node.stop()
        master.shutdown()


def test_corrupt_saved_settings_are_ignored_and_the_node_starts(
    bus: can.BusABC, tmp_path, caplog: pytest.LogCaptureFixture
) -> None:
    import json
    import struct

    params = tmp_path / "parameters.json"
    params.write_text(json.dumps({"format": "sva-node-parameters", "version": 1, "parameters": {
        "2300:01": "0000",  # 0 rpm: below the EDS LowLimit (100)
        "2300:02": struct.pack("<f", float("nan")).hex(),  # not a number
        "2301:02": struct.pack("<I", 1234).hex(),  # valid, but in a bad file: not used either
    }}, indent=1))
    with caplog.at_level("ERROR", logger="sva.node.storage"):
        node = make(bus, parameter_file=params)
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and '"2300:01" (line 5)' in errors[0], errors
    node.device.start()
    try:
        c = node.firmware.config
        assert c.controller.max_speed_rpm == 3000.0 and c.controller.eos_tolerance_deg == 0.3
        assert c.detector.recovery_time == pytest.approx(5.0)  # the whole file is ignored
        assert value(node, Sva.MAX_SPEED_RPM) == 3000
        assert not node.device.is_saved(0x2301, 2)
    finally:
        node.stop()


def test_saved_settings_the_firmware_refuses_are_ignored_as_a_whole(
    bus: can.BusABC, tmp_path, caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The replay of the parameter file runs the application's veto (as an SDO write would):
    a saved setting the firmware refuses makes the file ignored, with one error line, and the
    firmware keeps none of the file's settings (not even those replayed before it)."""
    import json
    import struct

    from sva.firmware import Firmware

    update = Firmware.update_settings

    def refusing(self: Firmware, **changes: float) -> None:
        if changes.get("stroke_timeout") == 77:  # within the EDS limits (5..600 s)
            raise ValueError("stroke_timeout 77 s refused by this firmware")
        update(self, **changes)

    monkeypatch.setattr(Firmware, "update_settings", refusing)
    params = tmp_path / "parameters.json"
    params.write_text(json.dumps({"format": "sva-node-parameters", "version": 1, "parameters": {
        "2300:01": struct.pack("<H", 1500).hex(),  # valid, replayed first
        "2300:03": struct.pack("<H", 77).hex(),
    }}, indent=1))
    with caplog.at_level("WARNING", logger="sva.node"):
        node = make(bus, parameter_file=params)
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and '"2300:03"' in errors[0] and "0x06090030" in errors[0], errors
    c = node.firmware.config.controller
    assert c.max_speed_rpm == 3000.0 and c.stroke_timeout == 60.0
    assert value(node, Sva.MAX_SPEED_RPM) == 3000 and value(node, Sva.STROKE_TIMEOUT_S) == 60
    assert not node.device.is_saved(*Sva.STROKE_TIMEOUT_S.key)
    assert not node.device.is_saved(*Sva.MAX_SPEED_RPM.key)
    # A file the firmware accepts reaches it.
    params.write_text(params.read_text().replace(struct.pack("<H", 77).hex(),
                                                 struct.pack("<H", 90).hex()))
    node = make(bus, parameter_file=params)
    c = node.firmware.config.controller
    assert c.max_speed_rpm == 1500.0 and c.stroke_timeout == 90.0
    assert node.device.is_saved(*Sva.STROKE_TIMEOUT_S.key)


def test_the_firmware_is_built_once_unless_a_replay_touched_it(
    bus: can.BusABC, tmp_path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No saved parameters: the firmware built before the device is the one the node runs.
    A replay of saved settings went through the veto into that firmware: a fresh one then."""
    import json
    import struct

    import sva.node.app as app
    from sva.firmware import Firmware

    built: list[Firmware] = []

    class Counted(Firmware):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            built.append(self)

    monkeypatch.setattr(app, "Firmware", Counted)
    node = make(bus)
    assert built == [node.firmware]
    built.clear()
    params = tmp_path / "parameters.json"
    params.write_text(json.dumps({"format": "sva-node-parameters", "version": 1, "parameters": {
        "2300:01": struct.pack("<H", 1500).hex()}}, indent=1))
    node = make(bus, parameter_file=params)
    assert len(built) == 2 and built[1] is node.firmware
    assert node.firmware.config.controller.max_speed_rpm == 1500.0
