"""The master heartbeat consumer of 0x2500 (armed from power-on) and EMCY across STOPPED."""

from __future__ import annotations

import struct

from sva.node.heartbeat import HeartbeatConsumer
from sva.profile import (
    Cia301,
    EmcyCode,
    MasterLossReaction,
    MasterState,
    NmtState,
    Sva,
)
from sva.profile.enums import STORE_SIGNATURE

from .conftest import NODE_ID, Rig, make_rig, wait_until

MASTER = 0x01
EMCY = 0x80 + NODE_ID
HB_TIME_MS = 500


def obj(rig: Rig, o) -> int:
    return int(rig.device.get_value(o.index, o.subindex))


def configure_master(rig: Rig, node_id: int = MASTER, time_ms: int = HB_TIME_MS) -> None:
    assert rig.download(*Sva.MASTER_NODE_ID.key, bytes([node_id])) is None
    assert rig.download(*Sva.MASTER_HEARTBEAT_MS.key, struct.pack("<H", time_ms)) is None


def master_heartbeat(rig: Rig, state: int = 0x05) -> None:
    """The master's heartbeat, received: handed over to the device, which stamps it with its
    fake clock (standing still meanwhile) less the frame's real age at the handover."""
    before = rig.device.stats.frames_received
    rig.send(0x700 + MASTER, bytes([state]))
    consumer = rig.device.heartbeat_consumer
    wait_until(lambda: rig.device.stats.frames_received > before
               and consumer.remote_state(MASTER) == state)
    heard = consumer.last_heard(MASTER)
    assert heard is not None and 0.0 <= rig.clock() - heard < 1.0


def emcy_codes(rig: Rig, since: int = 0) -> list[int]:
    return [struct.unpack_from("<H", d)[0] for d in rig.log.data(EMCY, since)]


def test_default_has_no_master_consumer(rig: Rig) -> None:
    assert obj(rig, Sva.MASTER_NODE_ID) == 0 and obj(rig, Sva.MASTER_HEARTBEAT_MS) == 0
    assert obj(rig, Sva.MASTER_LOSS_REACTION) == MasterLossReaction.FAIL_SAFE
    assert obj(rig, Sva.MASTER_STATE) == MasterState.NOT_MONITORED
    for _ in range(20):
        rig.tick(0.5)
    rig.upload(*Sva.MASTER_STATE.key)  # SDO round trip: every frame so far is in the log
    assert rig.log.frames(EMCY) == [] and rig.device.active_errors == {}


def test_master_configuration_is_validated(rig: Rig) -> None:
    assert rig.download(*Sva.MASTER_NODE_ID.key, bytes([NODE_ID])) == 0x06090030  # itself
    assert rig.download(*Sva.MASTER_NODE_ID.key, bytes([128])) == 0x06090031
    assert rig.download(*Sva.MASTER_LOSS_REACTION.key, bytes([4])) == 0x06090031
    assert rig.download(*Sva.MASTER_STATE.key, bytes([2])) == 0x06010002  # read-only
    assert obj(rig, Sva.MASTER_NODE_ID) == 0 and obj(rig, Sva.MASTER_STATE) == 0


def test_master_never_heard_after_power_on_is_lost_after_its_time(
        bus_factory, tmp_path) -> None:
    """Configured and saved (0x1010 sub 3), then a power cycle: the consumer is armed from
    boot; a master that never appears is lost after its time (a 0x1016 consumer would wait
    for its first heartbeat for ever)."""
    path = tmp_path / "params.json"
    first = make_rig(bus_factory, parameter_file=path)
    rig = next(first)
    configure_master(rig)
    assert rig.write_u32(0x1010, 3, STORE_SIGNATURE) is None
    for _ in first:
        pass
    second = make_rig(bus_factory, parameter_file=path)
    rig = next(second)
    try:
        assert obj(rig, Sva.MASTER_STATE) == MasterState.WAITING
        rig.tick(HB_TIME_MS / 1000 - 0.01)
        assert obj(rig, Sva.MASTER_STATE) == MasterState.WAITING
        assert rig.device.active_errors == {}
        rig.tick(0.02)
        data = rig.log.wait_count(EMCY, 1)[0]
        code, register = struct.unpack_from("<HB", data)
        assert (code, register & 0x10) == (EmcyCode.HEARTBEAT, 0x10)
        assert data[3:5] == bytes([MASTER, 0x80 | MasterLossReaction.FAIL_SAFE])
        assert obj(rig, Sva.MASTER_STATE) == MasterState.LOST
        assert obj(rig, Sva.MASTER_LOSSES) == 1
        assert rig.device.nmt_state == NmtState.PRE_OPERATIONAL  # 0x1029 sub 1 = 0
        master_heartbeat(rig)  # the master turns up after all
        assert rig.log.wait_count(EMCY, 2)[1] == bytes(8)  # error reset
        assert obj(rig, Sva.MASTER_STATE) == MasterState.ALIVE
        assert rig.device.get_value(*Cia301.ERROR_REGISTER.key) == 0
    finally:
        for _ in second:
            pass


def test_master_lost_and_back_while_running(rig: Rig) -> None:
    configure_master(rig)
    rig.start_operational()
    master_heartbeat(rig)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.ALIVE
    for _ in range(4):  # heartbeats in time keep it alive
        rig.tick(0.3)
        master_heartbeat(rig)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.ALIVE
    rig.tick(0.3)
    rig.tick(0.3)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.LOST
    assert rig.log.wait_count(EMCY, 1)[0][3] == MASTER
    assert rig.device.nmt_state == NmtState.PRE_OPERATIONAL
    for _ in range(5):  # lost once: no repeat
        rig.tick(0.3)
    assert obj(rig, Sva.MASTER_LOSSES) == 1
    master_heartbeat(rig)
    assert rig.log.wait_count(EMCY, 2)[1] == bytes(8)
    assert emcy_codes(rig) == [EmcyCode.HEARTBEAT, EmcyCode.ERROR_RESET]


def test_master_loss_listeners_hear_each_loss_once(rig: Rig) -> None:
    """The public listener (what the application reacts to): once per loss, after 0x2500
    shows it; a listener that fails costs neither the other listeners nor the EMCY."""
    heard: list[tuple[int, int, int]] = []

    def failing(node_id: int) -> None:
        raise RuntimeError("listener bug")

    rig.device.add_master_loss_listener(failing)
    rig.device.add_master_loss_listener(lambda node_id: heard.append(
        (node_id, obj(rig, Sva.MASTER_STATE), obj(rig, Sva.MASTER_LOSSES))))
    configure_master(rig)
    master_heartbeat(rig)
    rig.tick(0.3)
    assert heard == []
    rig.tick(0.3)
    assert heard == [(MASTER, MasterState.LOST, 1)]
    assert rig.log.wait_count(EMCY, 1)[0][3] == MASTER
    for _ in range(5):  # still lost: no second call
        rig.tick(0.3)
    master_heartbeat(rig)
    rig.tick(0.3)
    rig.tick(0.3)
    assert heard == [(MASTER, MasterState.LOST, 1), (MASTER, MasterState.LOST, 2)]


def test_another_consumer_write_keeps_the_master_lost(rig: Rig) -> None:
    """Reconfiguring 0x1016 must not make the master consumer forget that it timed out (the
    EMCY would then never be reset)."""
    configure_master(rig)
    rig.tick(0.6)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.LOST
    assert rig.write_u32(Cia301.HEARTBEAT_CONSUMER, 1, (0x30 << 16) | 1000) is None
    assert obj(rig, Sva.MASTER_STATE) == MasterState.LOST
    assert EmcyCode.HEARTBEAT in rig.device.active_errors
    master_heartbeat(rig)
    assert EmcyCode.HEARTBEAT not in rig.device.active_errors
    assert rig.log.wait_count(EMCY, 2)[1] == bytes(8)


def test_unconfiguring_a_lost_master_resets_the_emcy(rig: Rig) -> None:
    configure_master(rig)
    rig.tick(0.6)
    assert EmcyCode.HEARTBEAT in rig.device.active_errors
    assert rig.download(*Sva.MASTER_NODE_ID.key, bytes([0])) is None
    assert obj(rig, Sva.MASTER_STATE) == MasterState.NOT_MONITORED
    assert rig.log.wait_count(EMCY, 2)[1] == bytes(8)


def test_reset_communication_rearms_the_master_consumer(rig: Rig) -> None:
    configure_master(rig)
    rig.tick(0.6)
    assert obj(rig, Sva.MASTER_LOSSES) == 1
    mark = rig.log.mark()
    rig.nmt(0x82)
    rig.log.wait_count(0x700 + NODE_ID, 1, since=mark)  # boot-up
    assert obj(rig, Sva.MASTER_STATE) == MasterState.WAITING
    rig.tick(0.4)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.WAITING
    rig.tick(0.2)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.LOST
    assert obj(rig, Sva.MASTER_LOSSES) == 2


def test_master_replaces_a_0x1016_entry_of_the_same_node(rig: Rig) -> None:
    assert rig.write_u32(Cia301.HEARTBEAT_CONSUMER, 1, (MASTER << 16) | 2000) is None
    configure_master(rig)  # 500 ms, armed now
    rig.tick(0.6)
    assert obj(rig, Sva.MASTER_STATE) == MasterState.LOST


def test_error_reset_follows_when_leaving_stopped(rig: Rig) -> None:
    """0x1029 = STOPPED: the master is lost (EMCY, then STOPPED) and comes back while the node
    is STOPPED: no EMCY in STOPPED, the error reset on the way out of it."""
    assert rig.download(*Cia301.ERROR_BEHAVIOUR.key, b"\x02") is None
    configure_master(rig)
    rig.start_operational()
    master_heartbeat(rig)
    rig.tick(0.6)
    assert rig.device.nmt_state == NmtState.STOPPED
    rig.log.wait_count(EMCY, 1)  # sent before the node stopped
    assert emcy_codes(rig) == [EmcyCode.HEARTBEAT]
    master_heartbeat(rig)  # the fault clears while STOPPED
    assert EmcyCode.HEARTBEAT not in rig.device.active_errors
    assert rig.device.get_value(*Cia301.ERROR_REGISTER.key) == 0
    for _ in range(5):
        rig.tick(0.1)
        master_heartbeat(rig)
    mark = rig.log.mark()
    rig.nmt(0x01)
    wait_until(lambda: rig.device.nmt_state == NmtState.OPERATIONAL)
    rig.upload(*Sva.MASTER_STATE.key)  # SDO round trip: the log holds every frame so far
    assert emcy_codes(rig) == [EmcyCode.HEARTBEAT]  # nothing was sent in STOPPED
    rig.tick(0.01)
    assert rig.log.wait_count(EMCY, 1, since=mark) == [bytes(8)]
    rig.tick(0.3)
    master_heartbeat(rig)
    rig.tick(0.3)
    rig.upload(*Sva.MASTER_STATE.key)  # SDO round trip: the log holds every frame so far
    assert emcy_codes(rig) == [EmcyCode.HEARTBEAT, EmcyCode.ERROR_RESET]  # once


def test_error_raised_in_stopped_is_sent_when_leaving_it(rig: Rig) -> None:
    rig.nmt(0x02)
    wait_until(lambda: rig.device.nmt_state == NmtState.STOPPED)
    assert rig.device.raise_error(EmcyCode.POSITION_SENSOR, 0x81, b"\x01\x09")
    rig.tick(0.1)
    rig.nmt(0x80)  # PRE-OPERATIONAL: EMCY allowed again
    wait_until(lambda: rig.device.nmt_state == NmtState.PRE_OPERATIONAL)
    rig.upload(*Sva.MASTER_STATE.key)  # SDO round trip: the log holds every frame so far
    assert rig.log.frames(EMCY) == []
    rig.tick(0.01)
    data = rig.log.wait_count(EMCY, 1)[0]
    assert struct.unpack_from("<H", data)[0] == EmcyCode.POSITION_SENSOR
    assert data[3:5] == b"\x01\x09"


def test_consumer_arming_and_reconfiguration_unit() -> None:
    """HeartbeatConsumer alone: an armed producer times out unheard, a 0x1016 one does not;
    unchanged producers keep their state across configure(), changed ones start afresh."""
    lost: list[int] = []
    back: list[int] = []
    consumer = HeartbeatConsumer(lost.append, back.append)
    consumer.configure([(0x30 << 16) | 100], armed=(MASTER, 200), now=10.0)
    consumer.process(10.15)
    assert lost == []
    consumer.process(10.21)
    assert lost == [MASTER] and consumer.timed_out(MASTER) and not consumer.timed_out(0x30)
    consumer.configure([(0x30 << 16) | 100, (0x31 << 16) | 100], armed=(MASTER, 200), now=11.0)
    assert consumer.timed_out(MASTER)  # unchanged: still lost, waiting for its heartbeat
    consumer.on_heartbeat(0x700 + MASTER, b"\x05", 11.0)
    assert back == [MASTER] and not consumer.any_timed_out
    consumer.configure([], armed=(MASTER, 300), now=12.0)  # a new time: armed afresh
    assert consumer.remote_state(MASTER) is None and consumer.last_heard(MASTER) == 12.0
    assert not consumer.monitored(0x30)
    consumer.on_heartbeat(0x700 + MASTER, b"\x05\x00", 12.1)  # DLC 2: not a heartbeat
    consumer.process(12.31)
    assert lost == [MASTER, MASTER]
