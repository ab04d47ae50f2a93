"""HIL-style tests: a plain canopen master runs the actuator node through the bus.

Everything the master learns about the valve comes from the bus: position, torque and state
from the TPDOs (default mapping: TPDO1 = reported position + torque, TPDO2 = state, refusal,
status bytes, sensor flags), EMCY frames, heartbeats and SDO answers.

Every test runs on the in-process ``virtual`` bus and, where it exists, on SocketCAN ``vcan0``
(marker ``socketcan``; ``scripts/hil_vm.sh`` runs a subset in the vcan VM).
"""

from __future__ import annotations

import itertools
import math
import struct
import threading
from typing import Any

import pytest

from sva.profile import Command, FaultKind, Refusal, State

from .conftest import (
    COB_HEARTBEAT,
    COB_TPDO1,
    COB_TPDO2,
    FLAG_FAULTY,
    FLAG_INJECTED,
    FLAG_SUBSTITUTED,
    HB_BOOTUP,
    HB_PRE_OPERATIONAL,
    HB_STOPPED,
    POSITION,
    POSITION_FLAGS,
    POSITION_STATUS,
    STATE,
    STATUS_INVALID,
    STATUS_SUBSTITUTED,
    TORQUE,
    TORQUE_FLAGS,
    TRANSPORTS,
    Hil,
    poll_until,
)

pytestmark = pytest.mark.parametrize("transport", TRANSPORTS, indirect=True)

#: Simulated seconds one full stroke may take (nominal ~10 s, stroke timeout 60 s).
STROKE = 20.0
OPEN_DEG, CLOSED_DEG = 90.0, 0.0
EMCY_POSITION_SENSOR, EMCY_TORQUE_SENSOR, EMCY_RESET = 0x5001, 0x5002, 0x0000
ABORT_DEVICE_STATE = 0x08000022


def _moved_states(hil: Hil, since: int, start: State) -> list[int]:
    """States reported after ``since``, without the leading report(s) of ``start``."""
    seen = hil.states_seen(since)
    while seen and seen[0] == int(start):
        seen.pop(0)
    return seen


def _stroke(hil: Hil, cmd: Command, moving: State, end: State, start: State) -> int:
    """Command a stroke, wait for its end state on TPDO2; return the TPDO mark of the start."""
    mark = hil.tpdo.mark()
    assert hil.command(cmd) is None, f"{cmd.name} refused"
    hil.wait_state(end, STROKE, since=mark)
    assert _moved_states(hil, mark, start) == [int(moving), int(end)]
    return mark


def _settled_position(hil: Hil) -> float:
    """The reported position of a TPDO1 sent after the latest TPDO2 (the state is final)."""
    return float(hil.wait_position(lambda v: True, since=hil.tpdo.mark()).values[POSITION])


def _positions_while(hil: Hil, since: int, state: State) -> list[float]:
    """TPDO1 positions received while TPDO2 last reported ``state``."""
    current = None
    out = []
    for s in hil.tpdo.samples(since=since):
        if STATE in s.values:
            current = s.values[STATE]
        elif POSITION in s.values and current == int(state):
            out.append(float(s.values[POSITION]))
    return out


# ---- NMT, heartbeat ------------------------------------------------------------------------
def test_nmt_start_heartbeat_and_tpdos(hil: Hil) -> None:
    # After boot-up the node is PRE-OPERATIONAL: heartbeats, no PDOs.
    mark = hil.log.mark()
    hil.log.wait_count(COB_HEARTBEAT, 3, hil.timeout(), since=mark)
    assert set(hil.log.data(COB_HEARTBEAT, mark)) == {bytes([HB_PRE_OPERATIONAL])}
    assert hil.log.frames(COB_TPDO1) == [] and hil.log.frames(COB_TPDO2) == []
    assert hil.read(0x1017) == 100

    hil.start_operational()  # waits for heartbeat state byte 0x05
    assert hil.remote.nmt.state == "OPERATIONAL"  # canopen's view, from the heartbeat
    closed = hil.tpdo.wait(STATE, lambda v: True, hil.timeout())
    assert closed.values[STATE] == State.S4_CLOSED
    assert closed.values[POSITION_STATUS] == 0
    assert abs(_settled_position(hil) - CLOSED_DEG) < 1.0
    assert math.isfinite(hil.tpdo.latest(TORQUE))

    # STOPPED: heartbeat 0x04 and no TPDO after it.
    hil.remote.nmt.state = "STOPPED"
    stopped_at, _ = hil.log.wait_frame(
        COB_HEARTBEAT, lambda d: d == bytes([HB_STOPPED]), hil.timeout(), since=mark
    )
    hil.log.wait_count(COB_HEARTBEAT, 3, hil.timeout(), since=stopped_at)
    assert hil.log.frames(COB_TPDO1, stopped_at) == []
    assert hil.log.frames(COB_TPDO2, stopped_at) == []

    # And back: PRE-OPERATIONAL answers SDO again, OPERATIONAL sends TPDOs again.
    again = hil.log.mark()
    hil.remote.nmt.state = "PRE-OPERATIONAL"
    hil.wait_heartbeat(HB_PRE_OPERATIONAL, since=again)
    assert hil.read(0x1000) == 0x000001BB
    hil.start_operational()
    hil.log.wait_count(COB_TPDO1, 1, hil.timeout(), since=again)
    hil.log.wait_count(COB_TPDO2, 1, hil.timeout(), since=again)


# ---- PDO configuration by SDO ----------------------------------------------------------------
def test_tpdo1_remapped_and_retimed_by_sdo(hil: Hil) -> None:
    tp = hil.remote.tpdo[1]
    tp.clear()
    tp.add_variable(0x6103, 1)  # reported position, REAL32
    tp.add_variable(0x2002)  # state, UNSIGNED8
    tp.trans_type = 1  # every SYNC
    tp.inhibit_time = 0
    tp.event_timer = 0
    tp.enabled = True
    tp.save()

    # Read back, raw and through canopen's own PDO reader.
    assert hil.read(0x1A00, 0) == 2
    assert hil.read(0x1A00, 1) == 0x61030120
    assert hil.read(0x1A00, 2) == 0x20020008
    assert hil.read(0x1800, 1) == COB_TPDO1  # valid (bit 31 clear)
    assert hil.read(0x1800, 2) == 1
    tp.read()
    assert [(v.index, v.subindex, v.length) for v in tp.map] == [(0x6103, 1, 32), (0x2002, 0, 8)]
    assert tp.trans_type == 1 and tp.enabled

    hil.start_operational()
    # Synchronous: exactly one TPDO1 per SYNC, with the new content.
    for n in range(1, 6):
        mark = hil.log.mark()
        hil.network.sync.transmit()
        data = hil.log.wait_data(COB_TPDO1, lambda d: True, hil.timeout(), since=mark)
        assert len(data) == 5
        position, state = struct.unpack("<fB", data)
        assert abs(position - CLOSED_DEG) < 1.0 and state == State.S4_CLOSED
        assert len(hil.log.frames(COB_TPDO1)) == n
    sample = hil.tpdo.samples(pdo=1)[-1]
    assert set(sample.values) == {POSITION, STATE} and sample.values[STATE] == State.S4_CLOSED
    # No SYNC, no TPDO1 (TPDO2 is still event-driven and keeps coming).
    mark = hil.log.mark()
    hil.log.wait_count(COB_HEARTBEAT, 3, hil.timeout(), since=mark)
    assert hil.log.frames(COB_TPDO1, mark) == []

    # The mapping of a valid PDO cannot change; canopen's save() invalidates it first.
    assert hil.write(0x1A00, 0, 1) == 0x06010000
    tp.clear()
    tp.add_variable(0x2002)  # state only: constant while the valve rests
    tp.trans_type = 254
    tp.event_timer = 100  # ms
    tp.save()
    assert (hil.read(0x1800, 2), hil.read(0x1800, 5), hil.read(0x1A00, 0)) == (254, 100, 1)
    mark = hil.log.mark()
    hil.log.wait_count(COB_TPDO1, 4, hil.timeout(1.0), since=mark)
    sent = hil.log.frames(COB_TPDO1, mark)  # the state does not change: the event timer sends
    assert {bytes(m.data) for m in sent} == {bytes([State.S4_CLOSED])}
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(sent)]
    assert min(gaps) > 0.05, gaps  # 100 ms timer: never twice in quick succession


# ---- strokes ---------------------------------------------------------------------------------
def test_open_then_close_reported_by_tpdo(hil: Hil) -> None:
    hil.start_operational()
    hil.wait_state(State.S4_CLOSED)

    mark = _stroke(hil, Command.OPEN, State.S10_OPENING, State.S5_OPEN, State.S4_CLOSED)
    rising = _positions_while(hil, mark, State.S10_OPENING)
    assert len(rising) >= 5, rising
    assert rising[0] < 30.0 and max(rising) > 70.0
    assert all(b > a - 1.0 for a, b in itertools.pairwise(rising)), rising
    assert abs(_settled_position(hil) - OPEN_DEG) < 1.0
    torques = [abs(float(v)) for v in hil.tpdo.values(TORQUE, mark)]
    assert max(torques) > 20.0  # the motor works against the load while opening
    assert hil.tpdo.latest(POSITION_STATUS) == 0

    mark = _stroke(hil, Command.CLOSE, State.S9_CLOSING, State.S4_CLOSED, State.S5_OPEN)
    falling = _positions_while(hil, mark, State.S9_CLOSING)
    assert len(falling) >= 5 and falling[0] > 60.0 and min(falling) < 20.0
    assert abs(_settled_position(hil) - CLOSED_DEG) < 1.0
    assert hil.read(0x2004) == Command.CLOSE  # last accepted command
    assert hil.emcy() == []  # a healthy stroke raises nothing


def test_hold_in_mid_stroke_keeps_position(hil: Hil) -> None:
    hil.start_operational()
    mark = hil.tpdo.mark()
    assert hil.command(Command.OPEN) is None
    hil.wait_position(lambda v: v > 40.0, STROKE, since=mark, what="> 40")
    held = hil.tpdo.mark()
    assert hil.command(Command.HOLD) is None
    hil.wait_state(State.S6_HOLDING, since=held)
    hil.wait_sim_time(0.5)  # the motor stops
    still = hil.tpdo.mark()
    hil.wait_sim_time(2.0)
    # At rest the position moves less than its channel's value difference (0x6103 sub 6):
    # TPDO1 comes on its event timer, which runs in wall-clock time whatever the speed.
    poll_until(lambda: len(hil.tpdo.values(POSITION, still)) >= 2, hil.timeout(2.0),
               "two position TPDOs while holding")
    positions = [float(v) for v in hil.tpdo.values(POSITION, still)]
    assert len(positions) >= 2, positions
    assert min(positions) > 40.0 and max(positions) < 85.0
    assert max(positions) - min(positions) < 0.5, positions
    assert hil.read(0x2002) == State.S6_HOLDING
    assert set(hil.tpdo.values(STATE, still)) <= {State.S6_HOLDING}

    # Resume opening from hold (T12).
    _stroke(hil, Command.OPEN, State.S10_OPENING, State.S5_OPEN, State.S6_HOLDING)
    assert abs(_settled_position(hil) - OPEN_DEG) < 1.0


def test_reset_node_mid_stroke_leaves_the_valve_where_it_is(hil: Hil) -> None:
    """NMT reset node restarts the controller, not the valve: after the boot-up the reported
    position continues from where it was (it used to jump to 0 deg with the state CLOSED)."""
    hil.start_operational()
    mark = hil.tpdo.mark()
    assert hil.command(Command.OPEN) is None
    hil.wait_position(lambda v: v > 40.0, STROKE, since=mark, what="> 40")
    boot = hil.log.mark()
    hil.nmt(0x81)
    hil.log.wait_data(COB_HEARTBEAT, lambda d: d == bytes([HB_BOOTUP]), hil.timeout(), boot)
    # The node sends no TPDO between the reset and the NMT start below: the last one before
    # is where the valve was when the controller rebooted.
    before = float(hil.tpdo.values(POSITION, mark)[-1])
    assert before > 40.0
    assert hil.read(0x2002) == State.S6_HOLDING
    # (marked before the start: at rest the position moves less than its value difference,
    # so the TPDO1 that entering OPERATIONAL sends may be the only one for a while)
    after = hil.tpdo.mark()
    hil.start_operational()
    hil.wait_sim_time(1.0)  # the motor has stopped: the valve holds where it is
    positions = [float(v) for v in hil.tpdo.values(POSITION, after)]
    assert positions, "no TPDO1 after the restart"
    # The last TPDO1 may be one inhibit time (10 ms wall = 0.2 s simulated at 20x) older than
    # the reset, and the valve coasts for a period or two after the drive stops: at 9 deg/s
    # that is up to ~3 deg further on, never back towards 0.
    assert min(positions) > before - 0.5 and max(positions) < before + 3.5, (before, positions)
    assert max(positions) - min(positions) < 1.0, positions
    assert set(hil.tpdo.values(STATE, after)) <= {State.S6_HOLDING}
    # ... and it goes on from there.
    _stroke(hil, Command.OPEN, State.S10_OPENING, State.S5_OPEN, State.S6_HOLDING)
    assert abs(_settled_position(hil) - OPEN_DEG) < 1.0


def test_esd_closes_by_spring_then_preload(hil: Hil) -> None:
    hil.start_operational()
    _stroke(hil, Command.OPEN, State.S10_OPENING, State.S5_OPEN, State.S4_CLOSED)

    mark = _stroke(hil, Command.ESD, State.S7_ESD, State.S8_SAFE, State.S5_OPEN)
    closing = _positions_while(hil, mark, State.S7_ESD)
    assert closing and closing[0] > 60.0
    assert abs(_settled_position(hil) - CLOSED_DEG) < 1.5  # closed by the spring
    # ESD is latched: no stroke before the spring is preloaded again.
    assert hil.command(Command.OPEN) == ABORT_DEVICE_STATE
    assert hil.read(0x2003) == Refusal.ESD_LATCHED
    assert hil.read(0x2002) == State.S8_SAFE

    _stroke(hil, Command.PRELOAD, State.S3_PRELOADING, State.S4_CLOSED, State.S8_SAFE)
    assert abs(_settled_position(hil) - CLOSED_DEG) < 1.5
    mark = hil.tpdo.mark()
    assert hil.command(Command.OPEN) is None  # ready again
    hil.wait_state(State.S10_OPENING, since=mark)
    hil.wait_position(lambda v: v > 5.0, STROKE, since=mark, what="> 5")


# ---- sensor fault, substitution by the twin, recovery ---------------------------------------
def _inject_position_fault_in_open_stroke(hil: Hil) -> tuple[int, int]:
    """Open, inject ZERO_VOLT on the position sensor at ~30 deg; (TPDO mark, log mark)."""
    for sub, value in ((1, 1), (2, 1), (3, int(FaultKind.ZERO_VOLT)), (4, 0.0)):
        assert hil.write(0x2101, sub, value) is None
    hil.start_operational()
    mark, log_mark = hil.tpdo.mark(), hil.log.mark()
    assert hil.command(Command.OPEN) is None
    hil.wait_position(lambda v: v > 30.0, STROKE, since=mark, what="> 30")
    assert hil.write(0x2101, 5, 1) is None  # inject
    return mark, log_mark


def test_position_sensor_fault_substituted_by_twin_and_recovery(hil: Hil) -> None:
    mark, log_mark = _inject_position_fault_in_open_stroke(hil)

    emcy = hil.wait_emcy(EMCY_POSITION_SENSOR, hil.timeout(1.0), since=log_mark)
    _code, register, sensor, flags = struct.unpack_from("<HBBB", emcy)
    assert register & 0x81 == 0x81  # generic + manufacturer-specific
    assert sensor == 0x01 and flags & FLAG_FAULTY
    status = hil.tpdo.wait(
        POSITION_STATUS,
        lambda v: v & STATUS_SUBSTITUTED,
        hil.timeout(1.0),
        since=mark,
        what="substituted",
    )
    assert not status.values[POSITION_STATUS] & STATUS_INVALID  # the twin's value is valid
    wanted = FLAG_FAULTY | FLAG_SUBSTITUTED | FLAG_INJECTED
    hil.tpdo.wait(
        POSITION_FLAGS,
        lambda v: v & wanted == wanted,
        hil.timeout(1.0),
        since=mark,
        what="faulty, substituted, injected",
    )

    # The stroke completes on the twin's position.
    hil.wait_state(State.S5_OPEN, STROKE, since=mark)
    assert abs(_settled_position(hil) - OPEN_DEG) < 1.0
    assert hil.read(0x6103, 9) == pytest.approx(-30.0)  # the raw sensor: 0 V reads -30 deg
    assert hil.read(0x6103, 11) & STATUS_INVALID
    assert hil.tpdo.latest(POSITION_STATUS) & STATUS_SUBSTITUTED

    close = _stroke(hil, Command.CLOSE, State.S9_CLOSING, State.S4_CLOSED, State.S5_OPEN)
    assert abs(_settled_position(hil) - CLOSED_DEG) < 1.5
    assert all(v & STATUS_SUBSTITUTED for v in hil.tpdo.values(POSITION_STATUS, close))
    assert hil.read(0x1001) & 0x01  # error register: generic error while a sensor is faulty

    # Recovery: short recovery time, clear the fault -> EMCY reset, not substituted any more.
    assert hil.write(0x2301, 2, 200) is None
    assert hil.read(0x2301, 2) == 200
    before_clear, log_clear = hil.tpdo.mark(), hil.log.mark()
    assert hil.write(0x2101, 5, 2) is None  # clear
    reset = hil.wait_emcy(EMCY_RESET, hil.timeout(5.0), since=log_clear)
    assert reset == bytes(8)
    hil.tpdo.wait(
        POSITION_STATUS,
        lambda v: not v & (STATUS_SUBSTITUTED | STATUS_INVALID),
        hil.timeout(1.0),
        since=before_clear,
        what="not substituted",
    )
    hil.tpdo.wait(
        POSITION_FLAGS, lambda v: v == 0, hil.timeout(1.0), since=before_clear, what="flags clear"
    )
    assert hil.read(0x1001) == 0
    assert hil.read(0x1003, 0) >= 1
    history = [hil.read(0x1003, sub) & 0xFFFF for sub in range(1, hil.read(0x1003, 0) + 1)]
    assert EMCY_POSITION_SENSOR in history
    assert abs(hil.read(0x6103, 9) - CLOSED_DEG) < 2.0  # the sensor reads the valve again
    assert hil.read(0x2002) == State.S4_CLOSED


def test_position_fault_leaves_torque_sensor_healthy(hil: Hil) -> None:
    mark, log_mark = _inject_position_fault_in_open_stroke(hil)
    hil.wait_emcy(EMCY_POSITION_SENSOR, hil.timeout(1.0), since=log_mark)
    hil.wait_state(State.S5_OPEN, STROKE, since=mark)
    _stroke(hil, Command.CLOSE, State.S9_CLOSING, State.S4_CLOSED, State.S5_OPEN)
    hil.wait_sim_time(1.0)
    assert [c for c, _, _ in hil.emcy(log_mark)] == [EMCY_POSITION_SENSOR]
    assert all(v == 0 for v in hil.tpdo.values(TORQUE_FLAGS, mark))


# ---- stored parameters -----------------------------------------------------------------------
SAVE = 0x65766173  # "save"


def test_saved_settings_survive_reset_node_and_restart(hil_factory, tmp_path) -> None:
    params = tmp_path / "parameters.json"
    hil = hil_factory(parameter_file=params)
    assert hil.write(0x2301, 2, 1234) is None  # recovery time, ms
    assert hil.write(0x1010, 3, SAVE) is None  # save application parameters
    assert params.is_file()
    mark = hil.log.mark()
    hil.nmt(0x81)  # reset node: the application objects come back from the saved values
    hil.wait_heartbeat(HB_BOOTUP, since=mark)
    restarted = hil.read(0x2301, 2)
    hil.close()
    again = hil_factory(parameter_file=params)  # power cycle
    assert (restarted, again.read(0x2301, 2)) == (1234, 1234)


# ---- command against a publish in progress ----------------------------------------------------
# Regression: the loop takes its snapshot under the application lock and publishes it after;
# a command accepted in between must not be overwritten by that older snapshot (TPDO2 once
# reported S9, S5, S9, S4 for a close in the slow vcan VM). White box: the loop thread is held
# in ActuatorNode._publish, as a preemption would hold it, while the command goes in.
def test_command_during_publish_never_reports_the_old_state(
    hil: Hil, monkeypatch: pytest.MonkeyPatch
) -> None:
    hil.start_operational()
    _stroke(hil, Command.OPEN, State.S10_OPENING, State.S5_OPEN, State.S4_CLOSED)
    entered, released, published = threading.Event(), threading.Event(), threading.Event()
    after_publish: list[Any] = []
    publish = hil.node._publish

    def held_publish(*args: Any, **kwargs: Any) -> Any:
        if entered.is_set():
            return publish(*args, **kwargs)
        entered.set()
        released.wait(hil.timeout())
        try:
            return publish(*args, **kwargs)
        finally:  # what that publish left in the state object
            after_publish.append(hil.node.device.get_value(0x2002))
            published.set()

    monkeypatch.setattr(hil.node, "_publish", held_publish)
    assert entered.wait(hil.timeout())  # the loop holds a snapshot of S5
    mark = hil.tpdo.mark()
    try:
        assert hil.command(Command.CLOSE) is None
        assert hil.read(0x2002) == State.S9_CLOSING  # SDO is served meanwhile
    finally:
        released.set()
    assert published.wait(hil.timeout())
    assert after_publish == [State.S9_CLOSING]  # the older snapshot did not win
    hil.wait_state(State.S4_CLOSED, STROKE, since=mark)
    assert _moved_states(hil, mark, State.S5_OPEN) == [State.S9_CLOSING, State.S4_CLOSED]
