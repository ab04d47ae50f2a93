"""Random frames on the node's COB-IDs never crash it; it keeps answering afterwards."""

from __future__ import annotations

import logging
import random
import struct
import threading

import can
import pytest

from canutil import random_frame
from sva.node.dispatch import FrameDispatcher
from sva.profile import NmtState

from .conftest import NODE_ID, Rig, wait_until

FRAMES = 3000
SEED = 20250115
COBS = ([0x000, 0x080, 0x200 + NODE_ID, 0x300 + NODE_ID, 0x400 + NODE_ID, 0x500 + NODE_ID]
        + [0x600 + NODE_ID] * 4 + [0x720, 0x780 + NODE_ID, 0x100, 0x185])
SDO_COMMANDS = [0x00, 0x10, 0x21, 0x22, 0x23, 0x2B, 0x2F, 0x40, 0x60, 0x80, 0xA0]


def test_random_frames_never_crash(rig: Rig) -> None:
    rng = random.Random(SEED)
    assert rig.write_u32(0x1016, 1, (0x20 << 16) | 50) is None  # consumer subscribed too
    indices = [*sorted({e.index for e in rig.device.dictionary.entries()}), 0x3000, 0x1F00]
    rig.start_operational()
    bus = rig.network.bus
    assert bus is not None
    for n in range(FRAMES):
        bus.send(random_frame(rng, NODE_ID, indices, cobs=COBS, sdo_commands=SDO_COMMANDS))
        if n % 100 == 0:
            rig.tick(0.01)  # timers run during the storm as they would in the loop
    wait_until(
        lambda: rig.device.stats.frames_received + rig.device.stats.frames_ignored >= FRAMES,
        timeout=30.0,
    )
    stats = rig.device.stats
    assert stats.frames_received > FRAMES // 2
    assert stats.handler_errors == 0
    assert rig.device.running
    notifier = rig.device._notifier
    assert notifier is not None
    readers = [r for r in notifier._readers if isinstance(r, threading.Thread)]
    assert readers and all(r.is_alive() for r in readers)  # no receive thread died
    rig.nmt(0x82)  # the storm may have left it STOPPED or reconfigured: reset communication
    wait_until(lambda: rig.device.nmt_state == NmtState.PRE_OPERATIONAL)
    # Barrier: answers to the storm may still be on their way to the master's SDO client.
    rig.device.set_value(0x2200, 1, 1234.5)
    rig.send(0x600 + NODE_ID, bytes([0x40, 0x00, 0x22, 0x01, 0, 0, 0, 0]))
    marker = bytes([0x43, 0x00, 0x22, 0x01]) + struct.pack("<f", 1234.5)
    rig.log.wait_for(lambda frames: any(bytes(m.data) == marker for m in frames))
    assert rig.upload(0x1000) == struct.pack("<L", 0x1BB)
    assert rig.download(0x2300, 1, struct.pack("<H", 1234)) is None
    assert rig.upload(0x2300, 1) == struct.pack("<H", 1234)


def test_device_ignores_frames_after_stop(rig: Rig) -> None:
    rig.device.stop()
    rig.nmt(0x01)
    rig.send(0x600 + NODE_ID, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    assert rig.device.nmt_state == NmtState.INITIALISING
    rig.device.stop()  # twice is fine


def test_restart_after_stop(rig: Rig) -> None:
    rig.device.stop()
    rig.log.clear()
    rig.device.start()
    assert rig.log.wait_count(0x700 + NODE_ID, 1) == [b"\x00"]
    rig.start_operational()
    rig.send(0x200 + NODE_ID, bytes([2]) + struct.pack("<f", 10.0))
    wait_until(lambda: rig.device.get_value(0x2000) == 2)
    assert rig.upload(0x2001) == struct.pack("<f", 10.0)


def test_a_dead_bus_logs_once_per_state_change(caplog: pytest.LogCaptureFixture) -> None:
    """A bus that gave up raises on every receive (the Notifier calls on_error each time):
    one ERROR when receiving starts failing, one INFO when a frame comes in again."""
    dispatcher = FrameDispatcher(threading.RLock(), lambda: False)
    frame = can.Message(arbitration_id=0x701, data=[5], is_extended_id=False)
    with caplog.at_level(logging.DEBUG, logger="sva.node.dispatch"):
        for _ in range(200):
            dispatcher.on_error(can.CanOperationError("hub gave up"))
        dispatcher.on_message_received(frame)
        dispatcher.on_message_received(frame)
        for _ in range(3):
            dispatcher.on_error(can.CanOperationError("hub gone again"))
    lines = [(r.levelno, r.getMessage()) for r in caplog.records if r.levelno > logging.DEBUG]
    assert [level for level, _ in lines] == [logging.ERROR, logging.INFO, logging.ERROR]
    assert "hub gave up" in lines[0][1] and "200 receive errors" in lines[1][1]
    assert "hub gone again" in lines[2][1]
    assert dispatcher.bus_errors == 203
