"""TPDOs answer remote requests (CiA 301 RTR, COB-ID bit 30 clear), and only they."""

from __future__ import annotations

import struct
import time

import can

from canutil import FakeClock
from sva.bus import Hub, open_bus
from sva.node.device import CanopenDevice
from sva.node.dispatch import FrameDispatcher, ReceiveFilters

from .conftest import EDS, NODE_ID, TIMEOUT, Rig, wait_until
from .test_pdo import TPDO1, TPDO2, TPDO3, TPDO4, barrier, f32, operational

SDO_RX = 0x600 + NODE_ID
NMT = 0x000
NO_RTR = 1 << 30
INVALID = 1 << 31


def request(rig: Rig, can_id: int, dlc: int = 0) -> None:
    """A remote frame from the master (``dlc``: the length it asks for)."""
    rig.network.bus.send(can.Message(arbitration_id=can_id, is_extended_id=False,
                                     is_remote_frame=True, dlc=dlc))


def set_cob_id(rig: Rig, comm_index: int, cob_id: int) -> None:
    """Disable, then write the new COB-ID (CiA 301: changes only while invalid)."""
    assert rig.write_u32(comm_index, 1, cob_id | INVALID) is None
    assert rig.write_u32(comm_index, 1, cob_id) is None


def test_remote_request_is_answered_with_the_current_payload(rig: Rig) -> None:
    operational(rig)
    rig.device.set_value(0x2002, 0, 4)
    rig.device.publish_channel(0x6103, 1, 11.5)
    rig.tick(1.0)  # the changes and the event timers sent
    barrier(rig)
    rig.clock.advance(0.05)  # past the inhibit times (10 ms), before any event timer
    mark = rig.log.mark()
    ignored = rig.device.stats.frames_ignored
    request(rig, TPDO1)           # DLC 0, as python canopen sends it
    request(rig, TPDO2, dlc=6)    # DLC = the TPDO's length
    rig.log.wait_count(TPDO1, 1, since=mark)
    rig.log.wait_count(TPDO2, 1, since=mark)
    barrier(rig)
    assert rig.log.data(TPDO1, since=mark)[0][:4] == f32(11.5)
    assert rig.log.data(TPDO2, since=mark)[0][0] == 4
    assert len(rig.log.frames(TPDO3, since=mark)) == 0  # only what was asked for
    assert rig.device.stats.frames_ignored == ignored


def test_requests_inside_the_inhibit_time_give_one_frame_when_it_ends(rig: Rig) -> None:
    operational(rig)  # TPDO3 just sent: its 200 ms inhibit time runs
    barrier(rig)
    mark = rig.log.mark()
    for _ in range(5):
        request(rig, TPDO3)
    barrier(rig)
    rig.tick(0.1)
    barrier(rig)
    assert rig.log.frames(TPDO3, since=mark) == []  # not before the inhibit time ended
    rig.tick(0.1)
    rig.log.wait_count(TPDO3, 1, since=mark)
    rig.tick(0.3)  # well inside the 1 s event timer: nothing more is due
    barrier(rig)
    assert len(rig.log.frames(TPDO3, since=mark)) == 1  # five requests, one frame


def test_rtr_not_allowed_invalid_and_wrong_dlc_are_ignored(rig: Rig) -> None:
    set_cob_id(rig, 0x1801, TPDO2 | NO_RTR)
    operational(rig)
    rig.tick(1.0)
    barrier(rig)
    mark = rig.log.mark()
    ignored = rig.device.stats.frames_ignored
    request(rig, TPDO2)          # bit 30 set: RTR not allowed
    request(rig, TPDO4)          # TPDO4 invalid by default
    request(rig, TPDO1, dlc=3)   # neither 0 nor TPDO1's 8 bytes
    barrier(rig)
    wait_until(lambda: rig.device.stats.frames_ignored == ignored + 3)
    assert rig.log.frames(TPDO2, since=mark) == []
    assert rig.log.frames(TPDO4, since=mark) == []
    assert rig.log.frames(TPDO1, since=mark) == []


def test_remote_request_outside_operational_is_ignored(rig: Rig) -> None:
    ignored = rig.device.stats.frames_ignored
    request(rig, TPDO1)  # PRE-OPERATIONAL
    barrier(rig)
    operational(rig)
    rig.nmt(0x02)  # STOPPED
    wait_until(lambda: rig.device.nmt_state == 0x04)
    rig.tick(1.0)
    mark = rig.log.mark()
    request(rig, TPDO1)
    rig.nmt(0x80)  # PRE-OPERATIONAL again, so that the SDO barrier is served
    wait_until(lambda: rig.device.nmt_state == 0x7F)
    barrier(rig)
    assert rig.log.frames(TPDO1, since=mark) == []
    assert rig.device.stats.frames_ignored == ignored + 2


def test_remote_frames_reach_no_other_service(rig: Rig) -> None:
    operational(rig)
    rig.tick(1.0)
    barrier(rig)
    mark = rig.log.mark()
    ignored = rig.device.stats.frames_ignored
    for can_id in (SDO_RX, NMT, 0x080, 0x200 + NODE_ID, 0x700 + NODE_ID, 0x7E5, 0x123):
        request(rig, can_id, dlc=8)
    barrier(rig)
    wait_until(lambda: rig.device.stats.frames_ignored == ignored + 7)
    frames = rig.log.frames(since=mark)
    # the barrier's SDO answer only: no SDO abort, no PDO, no boot-up, no EMCY
    assert [m.arbitration_id for m in frames] == [0x580 + NODE_ID]
    assert rig.device.nmt_state == 0x05
    assert rig.device.stats.handler_errors == 0


def test_moved_cob_id_follows_and_receive_filters_let_requests_in(rig: Rig) -> None:
    assert isinstance(rig.device.listener, FrameDispatcher)
    filters = ReceiveFilters(rig.device.bus, rig.device.listener)
    filters.attach()
    try:
        _moved_cob_id(rig)
    finally:
        filters.detach()


def _moved_cob_id(rig: Rig) -> None:
    operational(rig)
    ids = {f["can_id"] for f in rig.device.bus.filters or []}
    assert {TPDO1, TPDO2, TPDO3} <= ids and TPDO4 not in ids  # TPDO4 is invalid
    new_id = 0x1A0 + NODE_ID
    set_cob_id(rig, 0x1800, new_id)
    ids = {f["can_id"] for f in rig.device.bus.filters or []}
    assert new_id in ids and TPDO1 not in ids
    set_cob_id(rig, 0x1801, TPDO2 | NO_RTR)
    assert TPDO2 not in {f["can_id"] for f in rig.device.bus.filters or []}
    rig.tick(1.0)
    barrier(rig)
    rig.clock.advance(0.05)  # past the 10 ms inhibit time
    mark = rig.log.mark()
    request(rig, TPDO1)   # the old CAN-ID: nobody's
    request(rig, new_id)
    rig.log.wait_count(new_id, 1, since=mark)
    barrier(rig)
    assert rig.log.frames(TPDO1, since=mark) == []
    assert struct.unpack("<f", rig.log.data(new_id, since=mark)[0][:4])[0] == \
        rig.device.get_value(0x6103, 1)



def test_a_remote_request_through_the_hub_is_answered() -> None:
    # the loopback hub (python-can-remote sessions, sva.bus.wire) relays remote frames:
    # master session -> hub -> node session, and the answer back
    clock = FakeClock()
    with Hub(port=0, channel="rtr-hub") as hub:
        node_bus, master_bus = open_bus(hub.url), open_bus(hub.url)
        device = CanopenDevice(node_bus, NODE_ID, EDS, clock=clock)
        try:
            device.start()
            _recv(master_bus, 0x700 + NODE_ID)  # boot-up
            master_bus.send(can.Message(arbitration_id=NMT, data=bytes([0x01, NODE_ID]),
                                        is_extended_id=False))
            _recv(master_bus, TPDO2)  # the initial transmission: OPERATIONAL
            clock.advance(0.05)  # past the inhibit times, no device timer run
            master_bus.send(can.Message(arbitration_id=TPDO2, is_extended_id=False,
                                        is_remote_frame=True, dlc=6))
            answer = _recv(master_bus, TPDO2)
            assert not answer.is_remote_frame and len(answer.data) == 6
            assert answer.data[0] == device.get_value(0x2002, 0)
        finally:
            device.stop()
            node_bus.shutdown()
            master_bus.shutdown()


def _recv(bus: can.BusABC, can_id: int, timeout: float = TIMEOUT) -> can.Message:
    """The next frame on ``can_id`` (others skipped), within ``timeout`` s or fail."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == can_id and not msg.is_remote_frame:
            return msg
    raise AssertionError(f"no frame on 0x{can_id:03X} within {timeout} s")
