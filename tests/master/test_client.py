"""SvaMaster against an in-process ActuatorNode: strokes, refusals, status, faults, PDOs."""

from __future__ import annotations

import struct
import time

import can
import pytest

from sva.master import (
    ChannelStatus,
    CommandRefused,
    EmcyRecord,
    MasterError,
    ProcessData,
    SensorFlags,
    SvaMaster,
    TestModeRefused,
    Timeout,
    TpdoConfig,
    UnexpectedState,
)
from sva.master.errors import ABORT_LOCAL_CONTROL
from sva.node.app import ActuatorNode
from sva.profile import (
    REFUSAL_TEXT,
    Command,
    EmcyCode,
    ErrorRegister,
    NmtState,
    PdoParameter,
    Refusal,
    Source,
    State,
    Sva,
    cob,
)
from sva.profile.objects import pdo_communication, pdo_mapping

from .conftest import (
    NODE_ID,
    TIMEOUT,
    BusFactory,
    FakeClock,
    FrameSpy,
    NodeDriver,
    driven,
    make_node,
    node_position,
    threads_on,
    wait_until,
)

TPDO1 = cob.TPDO_BASE[0] + NODE_ID
SDO_REQUEST = cob.sdo_rx(NODE_ID)
POSITION = Sva.POSITION.value.key
TORQUE = Sva.TORQUE.value.key
TWIN_POSITION = Sva.POSITION_TWIN.value.key
#: A HOLD applied at 30 deg stops the valve before this (deceleration included).
HELD_BELOW = 40.0


def device_mapping(node: ActuatorNode, number: int) -> tuple[tuple[int, int], ...] | None:
    """The TPDO's mapping as the device holds it (None if disabled)."""
    comm, mapping = pdo_communication("tpdo", number), pdo_mapping("tpdo", number)
    if int(node.device.get_value(comm, PdoParameter.COB_ID)) & cob.COB_ID_INVALID:
        return None
    count = int(node.device.get_value(mapping, 0))
    entries = [int(node.device.get_value(mapping, sub)) for sub in range(1, count + 1)]
    return tuple((e >> 16, e >> 8 & 0xFF) for e in entries)


def open_valve(master: SvaMaster) -> None:
    master.command(Command.OPEN)
    assert master.wait_for(State.S5_OPEN, TIMEOUT) == State.S5_OPEN


# -- connection and PDO configuration ----------------------------------------------------
def test_master_uses_the_mapping_read_from_the_device(operational: SvaMaster,
                                                      node: ActuatorNode) -> None:
    expected = {n: m for n in range(1, 5) if (m := device_mapping(node, n)) is not None}
    assert operational.tpdo_mapping == expected
    assert POSITION in expected[1] and Sva.STATE.key in expected[2]
    data = operational.process_data
    assert data.state == State.S4_CLOSED
    assert data.position is not None and abs(data.position) < 1.0
    sample = data.sample(*POSITION)
    assert sample is not None and sample.cob_id == TPDO1
    assert operational.nmt_state == "OPERATIONAL"


def test_close_stops_the_notifier_and_leaves_the_bus_open(buses: BusFactory, channel: str,
                                                          node: ActuatorNode) -> None:
    bus = buses()
    before = len(threads_on(channel))  # the node's notifier
    with SvaMaster(bus, NODE_ID) as master:
        master.ensure_operational()
        assert len(threads_on(channel)) == before + 1
    assert not master.connected
    assert len(threads_on(channel)) == before
    with pytest.raises(MasterError):
        master.status()
    bus.recv(0)  # still open: no exception
    master.close()  # twice is fine


# -- strokes -------------------------------------------------------------------------------
def test_open_reaches_s5_with_position_from_tpdo1(operational: SvaMaster, driver: NodeDriver,
                                                  spy: FrameSpy) -> None:
    seen: list[ProcessData] = []
    # The node stands mid-stroke until the waiting master has shown progress there: however
    # slowly the waiting thread runs, it cannot miss the whole stroke.
    mid = driver.hold_at(lambda n: node_position(n) > 45.0)

    def progress(data: ProcessData) -> None:
        seen.append(data)
        if data.position is not None and 10.0 < data.position < 80.0:
            mid.release()

    operational.command(Command.OPEN)
    spy.sync()
    sdo_before = spy.count(SDO_REQUEST)
    assert sdo_before > 0  # the spy does see the master's SDO requests
    state = operational.wait_for(State.S5_OPEN, TIMEOUT, progress)
    assert state == State.S5_OPEN
    spy.sync()
    assert spy.count(SDO_REQUEST) == sdo_before, "wait_for polled by SDO"
    positions = [d.position for d in seen if d.position is not None]
    assert positions[-1] > 89.0
    assert any(10.0 < p < 80.0 for p in positions), "no progress seen mid-stroke"
    assert State.S10_OPENING in {d.state for d in seen}
    last = operational.process_data.sample(*POSITION)
    assert last is not None and last.cob_id == TPDO1


def test_close_after_open(operational: SvaMaster) -> None:
    open_valve(operational)
    operational.command(Command.CLOSE)
    assert operational.wait_for(State.S4_CLOSED, TIMEOUT) == State.S4_CLOSED
    position = operational.process_data.position
    assert position is not None and abs(position) < 1.0


def test_hold_in_mid_stroke(operational: SvaMaster, driver: NodeDriver) -> None:
    mid = driver.hold_at(lambda n: node_position(n) > 30.0)  # until the HOLD is in
    operational.command(Command.OPEN)
    data = operational.wait_until(lambda d: (d.position or 0.0) > 30.0, TIMEOUT)
    assert data.state == State.S10_OPENING
    operational.command(Command.HOLD)
    mid.release()
    assert operational.wait_for(State.S6_HOLDING, TIMEOUT) == State.S6_HOLDING
    held = operational.process_data.position
    assert held is not None and 30.0 < held < HELD_BELOW
    # it stays there: three more TPDO1 frames later the position has not moved
    image = operational.process_data
    first = image.sample(*POSITION)
    assert first is not None
    later = operational.wait_until(
        lambda d: (s := d.sample(*POSITION)) is not None and s.seq > first.seq + 2, TIMEOUT)
    assert later.position is not None and abs(later.position - held) < 1.0
    assert later.state == State.S6_HOLDING


def test_esd_then_preload(operational: SvaMaster, node: ActuatorNode) -> None:
    open_valve(operational)
    operational.command(Command.ESD)
    assert operational.wait_for(State.S8_SAFE, TIMEOUT) == State.S8_SAFE
    after = operational.wait_until(  # a position sent after the state
        lambda d: (s := d.sample(*POSITION)) is not None and s.seq > (d.state_seq or 0), TIMEOUT)
    position = after.position
    closed = node.config.controller.closed_tolerance_deg
    assert position is not None and abs(position) <= closed + 0.5  # closed by the spring
    operational.command(Command.PRELOAD)
    assert operational.wait_for(State.S4_CLOSED, TIMEOUT) == State.S4_CLOSED


def test_goto_mid_position_holds(operational: SvaMaster, node: ActuatorNode) -> None:
    operational.goto(45.0)
    assert operational.wait_for({State.S4_CLOSED, State.S5_OPEN, State.S6_HOLDING},
                                TIMEOUT) == State.S6_HOLDING
    position = operational.process_data.position
    assert position is not None and abs(position - 45.0) < 1.5
    assert float(node.device.get_value(*Sva.TARGET.key)) == pytest.approx(45.0)


def test_no_op_command_completes_on_the_unchanged_state(operational: SvaMaster) -> None:
    operational.command(Command.ESD)
    operational.wait_for(State.S8_SAFE, TIMEOUT)
    operational.command(Command.ESD)  # accepted without a transition in S8
    assert operational.wait_for(State.S8_SAFE, TIMEOUT) == State.S8_SAFE


# -- refusals ------------------------------------------------------------------------------
def test_open_in_s8_is_refused_esd_latched(operational: SvaMaster, node: ActuatorNode) -> None:
    operational.command(Command.ESD)
    operational.wait_for(State.S8_SAFE, TIMEOUT)
    with pytest.raises(CommandRefused) as info:
        operational.command(Command.OPEN)
    assert info.value.reason == Refusal.ESD_LATCHED
    assert info.value.command == Command.OPEN
    assert info.value.text == REFUSAL_TEXT[Refusal.ESD_LATCHED]
    assert int(node.device.get_value(*Sva.REFUSAL.key)) == Refusal.ESD_LATCHED
    data = operational.wait_until(lambda d: d.last_refusal == Refusal.ESD_LATCHED, TIMEOUT)
    assert data.state == State.S8_SAFE


def test_open_when_open_is_refused_with_the_device_reason(operational: SvaMaster,
                                                          node: ActuatorNode) -> None:
    open_valve(operational)
    with pytest.raises(CommandRefused) as info:
        operational.command(Command.OPEN)
    assert info.value.reason == Refusal.ALREADY_THERE
    assert info.value.reason == int(node.device.get_value(*Sva.REFUSAL.key))
    assert info.value.text == REFUSAL_TEXT[info.value.reason]


def test_goto_outside_the_travel_is_refused(operational: SvaMaster) -> None:
    with pytest.raises(CommandRefused) as info:
        operational.goto(120.0)
    assert info.value.reason == Refusal.TARGET_OUT_OF_RANGE
    with pytest.raises(ValueError):
        operational.command(Command.GOTO)  # no target


def test_wait_for_times_out(operational: SvaMaster) -> None:
    start = time.monotonic()
    with pytest.raises(Timeout) as info:
        operational.wait_for(State.S5_OPEN, 0.3)
    assert isinstance(info.value, TimeoutError)
    assert time.monotonic() - start >= 0.3  # not before its time (no upper bound: load)
    assert "S4_CLOSED" in str(info.value)


def test_wait_for_stops_on_an_unexpected_state(operational: SvaMaster, driver: NodeDriver,
                                               buses: BusFactory) -> None:
    # the node stands at 20 deg until the ESD is in: it lands mid-stroke on any machine
    mid = driver.hold_at(lambda n: node_position(n) > 20.0)
    with SvaMaster(buses(), NODE_ID) as other:
        def esd_mid_stroke(data: ProcessData) -> None:
            if (data.position or 0.0) > 20.0 and data.state == State.S10_OPENING \
                    and not mid.released:
                other.command(Command.ESD)
                mid.release()

        operational.command(Command.OPEN)
        with pytest.raises(UnexpectedState) as info:
            operational.wait_for(State.S5_OPEN, TIMEOUT, esd_mid_stroke,
                                 unexpected={State.S7_ESD, State.S8_SAFE})
    assert info.value.state in (State.S7_ESD, State.S8_SAFE)


# -- status, fault injection, EMCY ---------------------------------------------------------
def test_status_through_a_position_sensor_fault(operational: SvaMaster) -> None:
    m = operational
    m.sdo_write(*Sva.RECOVERY_TIME_MS.key, 500)  # 0.5 s (simulated) before the sensor is back
    assert m.sdo_read(*Sva.RECOVERY_TIME_MS.key) == 500
    st = m.status()
    assert st.state == State.S4_CLOSED and st.nmt_state == "OPERATIONAL"
    assert st.position_source == Source.SENSOR and st.torque_source == Source.SENSOR
    assert st.position_flags == SensorFlags(0)
    assert st.twin_position is not None and st.twin_via == "tpdo"
    assert st.estimates is not None and 0.0 < st.estimates.eta_open.value <= 1.0
    assert st.estimates.coulomb_friction.variance > 0.0
    assert st.read_by_sdo == ()

    t0 = time.monotonic()
    m.inject_fault("position", "ZERO_VOLT")
    rec = m.wait_for_emcy(EmcyCode.POSITION_SENSOR, TIMEOUT, after=t0)
    assert rec.sensor == "position"
    assert rec.sensor_flags is not None and SensorFlags.FAULTY in rec.sensor_flags
    substituted = SensorFlags.FAULTY | SensorFlags.SUBSTITUTED | SensorFlags.INJECTED
    m.wait_until(lambda d: d.position_source == Source.TWIN
                 and substituted in (d.position_flags or SensorFlags(0)), TIMEOUT)
    st = m.status()
    assert st.position_source == Source.TWIN
    assert st.torque_source == Source.SENSOR
    assert st.position_status is not None and ChannelStatus.SUBSTITUTED in st.position_status
    assert st.position_flags is not None
    assert substituted in st.position_flags
    assert [r.code for r in st.active_emcy] == [EmcyCode.POSITION_SENSOR]
    assert st.error_register is not None and st.error_register & ErrorRegister.GENERIC
    assert st.error_history and st.error_history[0] & 0xFFFF == EmcyCode.POSITION_SENSOR

    t1 = time.monotonic()
    m.clear_fault("position")
    reset = m.wait_for_emcy(EmcyCode.ERROR_RESET, TIMEOUT, after=t1)
    assert reset.is_reset
    m.wait_until(lambda d: d.position_source == Source.SENSOR and d.position_flags is not None
                 and SensorFlags.FAULTY not in d.position_flags, TIMEOUT)
    st = m.status()
    assert st.position_source == Source.SENSOR
    assert st.position_flags is not None and SensorFlags.FAULTY not in st.position_flags
    assert st.active_emcy == ()
    assert [r.code for r in st.emcy] == [EmcyCode.POSITION_SENSOR, EmcyCode.ERROR_RESET]
    assert st.to_dict()["position"]["source"] == "sensor"


def test_emcy_callbacks_and_canopen_consumer(operational: SvaMaster) -> None:
    got: list[EmcyRecord] = []
    operational.add_emcy_callback(got.append)
    operational.inject_fault("torque", "ZERO_VOLT")
    operational.wait_for_emcy(EmcyCode.TORQUE_SENSOR, TIMEOUT)
    operational.remove_emcy_callback(got.append)
    assert [r.code for r in got] == [EmcyCode.TORQUE_SENSOR]
    assert got[0].sensor == "torque"
    # forwarded to canopen's consumer
    assert [e.code for e in operational.node.emcy.log] == [EmcyCode.TORQUE_SENSOR]


def test_fault_injection_refused_without_test_mode(buses: BusFactory, clock: FakeClock
                                                    ) -> None:
    node = make_node(buses, clock, test_mode=False)
    with driven(node, clock), SvaMaster(buses(), NODE_ID) as master:
        with pytest.raises(TestModeRefused) as info:
            master.inject_fault("position", "STUCK", 10.0)
        assert info.value.code == ABORT_LOCAL_CONTROL
        assert "test mode" in str(info.value)
        assert int(node.device.get_value(*Sva.POSITION_FLAGS.key)) == 0


def test_unknown_sensor_and_kind(master: SvaMaster) -> None:
    with pytest.raises(ValueError):
        master.inject_fault("pressure", "STUCK")
    with pytest.raises(KeyError):
        master.inject_fault("position", "MELTED")
    with pytest.raises(ValueError):
        master.inject_fault("position", 0)


# -- PDO remapping ------------------------------------------------------------------------
def test_twin_read_by_sdo_when_tpdo3_is_disabled(operational: SvaMaster,
                                                 node: ActuatorNode) -> None:
    mapping = operational.configure_pdos({3: TpdoConfig((TWIN_POSITION,), enabled=False)})
    assert 3 not in mapping and device_mapping(node, 3) is None
    assert TWIN_POSITION not in operational.mapped_objects()
    st = operational.status()
    assert st.twin_via == "sdo"
    assert TWIN_POSITION in st.read_by_sdo and POSITION not in st.read_by_sdo
    assert st.twin_position is not None and abs(st.twin_position) < 1.0


def test_remapped_tpdo1_is_decoded_with_the_new_mapping(operational: SvaMaster,
                                                        node: ActuatorNode) -> None:
    mapping = operational.configure_pdos({1: TpdoConfig((TORQUE, POSITION), event_timer=50)})
    assert mapping[1] == (TORQUE, POSITION) == device_mapping(node, 1)
    assert int(node.device.get_value(pdo_communication("tpdo", 1), PdoParameter.EVENT_TIMER)) \
        == 50
    open_valve(operational)
    data = operational.wait_until(
        lambda d: (s := d.sample(*POSITION)) is not None and s.value > 85.0, TIMEOUT)
    assert data.position is not None and data.torque is not None
    assert abs(data.position - float(node.device.get_value(*POSITION))) < 5.0
    assert abs(data.torque - data.position) > 20.0  # not mixed up


def test_reset_node_restores_the_mapping_and_the_master_rereads_it(
        operational: SvaMaster, node: ActuatorNode) -> None:
    default = operational.tpdo_mapping[1]
    operational.configure_pdos({1: TpdoConfig((TORQUE, POSITION))})
    assert operational.tpdo_mapping[1] == (TORQUE, POSITION)
    operational.nmt("reset", wait=True)
    operational.ensure_operational()
    assert operational.tpdo_mapping[1] == default == device_mapping(node, 1)
    assert operational.wait_for_process_data().state == State.S4_CLOSED


def test_nmt_commands_with_heartbeat_confirmation(master: SvaMaster,
                                                  node: ActuatorNode) -> None:
    master.nmt("start", wait=True)
    assert node.device.nmt_state == NmtState.OPERATIONAL
    master.nmt("stop", wait=True)
    assert node.device.nmt_state == NmtState.STOPPED and master.nmt_state == "STOPPED"
    master.ensure_operational()  # SDO is dead in STOPPED: the master starts the node first
    assert node.device.nmt_state == NmtState.OPERATIONAL
    master.nmt("preop")
    wait_until(lambda: node.device.nmt_state == NmtState.PRE_OPERATIONAL)
    with pytest.raises(ValueError):
        master.nmt("explode")


# -- robustness ----------------------------------------------------------------------------
def test_short_frames_are_ignored(operational: SvaMaster, buses: BusFactory) -> None:
    later: list[bytes] = []  # a subscriber after the master's on the same COB-ID

    def after_the_master(can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 8:
            later.append(bytes(data))

    operational.network.subscribe(TPDO1, after_the_master)
    other = buses()
    other.send(can_message(TPDO1, b"\x01\x02"))
    other.send(can_message(cob.emcy(NODE_ID), b"\x01\x50\x81"))  # a 3-byte EMCY
    wait_until(lambda: operational.bad_pdo_frames == 1 and len(operational.emcy_history) == 1)
    rec = operational.emcy_history[0]
    assert (rec.code, rec.register, rec.length) == (EmcyCode.POSITION_SENSOR, 0x81, 3)
    assert operational.node.emcy.log == []  # not forwarded: canopen's consumer needs 8 bytes
    assert later == [b"\x01\x02"]  # the bad frame did not stop canopen's dispatch
    data = operational.wait_until(lambda d: d.position is not None, TIMEOUT)
    assert data.position is not None and abs(data.position) < 1.0


def test_emcy_record_decoding() -> None:
    frame = struct.pack("<HB5s", EmcyCode.POSITION_SENSOR, 0x81,
                        bytes([0x01, 0x19, 0x01, 0x10, 0x00]))
    rec = EmcyRecord.decode(frame, 1.0, 2.0)
    assert rec.sensor == "position"
    assert rec.sensor_flags == SensorFlags.FAULTY | SensorFlags.SUBSTITUTED | \
        SensorFlags.INJECTED
    assert rec.register_bits == ["generic", "manufacturer"]
    assert not rec.is_reset and "position sensor" in rec.description
    assert EmcyRecord.decode(bytes(8), 0, 0).is_reset
    assert EmcyRecord.decode(struct.pack("<HB5s", EmcyCode.HEARTBEAT, 0x10, b""), 0, 0
                             ).description \
        == "life guard / heartbeat error"
    assert EmcyRecord.decode(struct.pack("<HB5s", 0x3210, 0x04, b""), 0, 0).description \
        == "voltage"


def can_message(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def test_stroke_timeout_fault_then_reset(operational: SvaMaster) -> None:
    # stroke timeout 5 s (simulated): a stroke takes ~10
    operational.sdo_write(*Sva.STROKE_TIMEOUT_S.key, 5)
    t0 = time.monotonic()
    operational.command(Command.OPEN)
    assert operational.wait_for(State.S11_FAULT, TIMEOUT) == State.S11_FAULT
    fault = operational.wait_for_emcy(EmcyCode.DEVICE_SPECIFIC, TIMEOUT, after=t0)
    assert fault.description == "actuator fault (S11)"
    with pytest.raises(CommandRefused) as info:
        operational.command(Command.OPEN)
    assert info.value.reason == Refusal.FAULT_ACTIVE
    operational.command(Command.RESET)
    assert operational.wait_for({State.S8_SAFE, State.S4_CLOSED}, TIMEOUT,
                                unexpected={State.S11_FAULT}) == State.S8_SAFE
    assert operational.status().active_emcy == ()
