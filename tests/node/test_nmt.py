"""NMT slave: boot-up, state commands, reset node / reset communication."""

from __future__ import annotations

import struct

from sva.profile import NmtState

from .conftest import NODE_ID, Rig, wait_until

HB = 0x700 + NODE_ID


def test_boot_up_then_pre_operational(idle_rig: Rig) -> None:
    rig = idle_rig
    assert rig.device.nmt_state == NmtState.INITIALISING
    rig.device.start()
    assert rig.log.wait_count(HB, 1) == [b"\x00"]
    assert rig.device.nmt_state == NmtState.PRE_OPERATIONAL
    rig.tick(1.0)  # producer time 1000 ms by default
    assert rig.log.wait_count(HB, 2)[1] == b"\x7f"


def test_start_stop_pre_operational(rig: Rig) -> None:
    for command, state in [
        (0x01, NmtState.OPERATIONAL),
        (0x02, NmtState.STOPPED),
        (0x80, NmtState.PRE_OPERATIONAL),
        (0x01, NmtState.OPERATIONAL),
        (0x80, NmtState.PRE_OPERATIONAL),
    ]:
        rig.nmt(command)
        wait_until(lambda state=state: rig.device.nmt_state == state)


def test_heartbeat_byte_follows_state(rig: Rig) -> None:
    rig.nmt(0x02)
    wait_until(lambda: rig.device.nmt_state == NmtState.STOPPED)
    rig.tick(1.0)
    assert rig.log.wait_count(HB, 2)[-1] == b"\x04"
    rig.nmt(0x01)
    wait_until(lambda: rig.device.nmt_state == NmtState.OPERATIONAL)
    rig.tick(1.0)
    assert rig.log.wait_count(HB, 3)[-1] == b"\x05"


def test_broadcast_and_other_node(rig: Rig) -> None:
    rig.nmt(0x01, node_id=NODE_ID + 1)  # someone else
    rig.nmt(0x02, node_id=0)  # everybody: stop
    wait_until(lambda: rig.device.nmt_state == NmtState.STOPPED)
    rig.nmt(0x01, node_id=0)
    wait_until(lambda: rig.device.nmt_state == NmtState.OPERATIONAL)


def test_malformed_nmt_frames_are_ignored(rig: Rig) -> None:
    rig.send(0x000, b"\x02")  # too short
    rig.send(0x000, bytes([0x02, NODE_ID, 0]))  # too long
    rig.send(0x000, bytes([0x55, NODE_ID]))  # unknown command
    rig.nmt(0x01)
    wait_until(lambda: rig.device.nmt_state == NmtState.OPERATIONAL)
    assert rig.device._nmt.ignored == 3


def test_reset_communication_reloads_comm_objects(rig: Rig) -> None:
    assert rig.download(0x1017, 0, struct.pack("<H", 250)) is None
    assert rig.download(0x2300, 1, struct.pack("<H", 1500)) is None  # application object
    rig.start_operational()
    rig.log.clear()
    rig.nmt(0x82)
    assert rig.log.wait_count(HB, 1) == [b"\x00"]
    assert rig.device.nmt_state == NmtState.PRE_OPERATIONAL
    assert struct.unpack("<H", rig.upload(0x1017))[0] == 1000
    assert struct.unpack("<H", rig.upload(0x2300, 1))[0] == 1500  # untouched
    rig.tick(1.0)
    assert rig.log.wait_count(HB, 2)[1] == b"\x7f"


def test_reset_node_reloads_application_and_calls_hooks(rig: Rig) -> None:
    calls: list[int] = []
    rig.device.add_reset_hook(lambda: calls.append(int(rig.device.get_value(0x2300, 1))))
    assert rig.download(0x2300, 1, struct.pack("<H", 1500)) is None
    assert rig.download(0x1017, 0, struct.pack("<H", 250)) is None
    rig.device.set_value(0x2002, 0, 4)
    rig.log.clear()
    rig.nmt(0x81)
    assert rig.log.wait_count(HB, 1) == [b"\x00"]
    assert calls == [3000]  # hook ran after the application objects were reloaded
    assert rig.device.get_value(0x2002) == 1
    assert struct.unpack("<H", rig.upload(0x2300, 1))[0] == 3000
    assert struct.unpack("<H", rig.upload(0x1017))[0] == 1000


def test_reset_restores_saved_values(saving_rig: Rig) -> None:
    rig = saving_rig
    assert rig.download(0x1017, 0, struct.pack("<H", 250)) is None
    assert rig.download(0x2300, 3, struct.pack("<H", 120)) is None
    assert rig.write_u32(0x1010, 1, 0x65766173) is None  # "save" all
    assert rig.download(0x1017, 0, struct.pack("<H", 400)) is None
    assert rig.download(0x2300, 3, struct.pack("<H", 200)) is None
    rig.log.clear()
    rig.nmt(0x81)
    rig.log.wait_count(HB, 1)
    assert struct.unpack("<H", rig.upload(0x1017))[0] == 250
    assert struct.unpack("<H", rig.upload(0x2300, 3))[0] == 120
    rig.tick(0.25)
    rig.log.wait_count(HB, 2)


def test_state_listener(rig: Rig) -> None:
    seen: list[tuple[int, int]] = []
    rig.device.add_state_listener(lambda old, new: seen.append((old, new)))
    rig.start_operational()
    assert seen == [(NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)]
