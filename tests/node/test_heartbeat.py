"""Heartbeat producer (0x1017) and consumer (0x1016)."""

from __future__ import annotations

import itertools
import struct
import threading
import time

import can

from sva.profile import NmtState

from .conftest import NODE_ID, Rig, make_rig, wait_until

HB = 0x700 + NODE_ID


def set_period(rig: Rig, ms: int) -> None:
    assert rig.download(0x1017, 0, struct.pack("<H", ms)) is None


def test_period_follows_0x1017_live(rig: Rig) -> None:
    rig.tick(0.999)
    rig.tick(0.001)
    assert len(rig.log.wait_count(HB, 2)) == 2  # boot-up + first heartbeat at 1000 ms
    set_period(rig, 100)
    rig.log.clear()
    for _ in range(10):
        rig.tick(0.1)
    assert rig.log.wait_count(HB, 10) == [b"\x7f"] * 10
    set_period(rig, 0)
    rig.log.clear()
    for _ in range(20):
        rig.tick(0.1)
    set_period(rig, 50)  # the SDO round trip is the barrier: nothing was sent in between
    assert rig.log.frames(HB) == []
    rig.tick(0.05)
    assert rig.log.wait_count(HB, 1) == [b"\x7f"]


def test_late_process_does_not_burst(rig: Rig) -> None:
    set_period(rig, 100)
    rig.log.clear()
    rig.tick(1.05)  # ten periods late
    rig.tick(0.01)
    set_period(rig, 100)
    assert len(rig.log.frames(HB)) == 1


def test_real_clock_intervals(bus_factory) -> None:
    """With the real clock and a loop thread, intervals are about the period."""
    rig_iter = make_rig(bus_factory, start=False, device_clock=time.monotonic)
    rig = next(rig_iter)
    device = rig.device
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            device.process(time.monotonic())
            stop.wait(0.002)

    thread = threading.Thread(target=loop, daemon=True)
    device.start()
    thread.start()
    try:
        set_period(rig, 50)
        rig.log.clear()
        frames = rig.log.wait_for(lambda f: sum(m.arbitration_id == HB for m in f) >= 6)
        stamps = [m.timestamp for m in frames if m.arbitration_id == HB]
        gaps = [b - a for a, b in itertools.pairwise(stamps)]
        assert all(0.01 < gap < 0.5 for gap in gaps), gaps
        set_period(rig, 0)
        count = len(rig.log.frames(HB))
        stop.wait(0.3)  # let the loop run: no heartbeat may come
        assert len(rig.log.frames(HB)) <= count + 1  # at most one already in flight
    finally:
        stop.set()
        thread.join()
        for _ in rig_iter:
            pass


def test_consumer_timeout_raises_emcy_and_goes_pre_op(rig: Rig) -> None:
    remote = 0x20
    assert rig.write_u32(0x1016, 1, (remote << 16) | 200) is None
    rig.start_operational()
    emcy = 0x80 + NODE_ID
    rig.tick(1.0)  # no heartbeat from the remote yet: monitoring not started
    rig.send(0x700 + remote, b"\x05")
    wait_until(lambda: rig.device.heartbeat_consumer.remote_state(remote) == 5)
    assert rig.log.frames(emcy) == []
    rig.tick(0.1)
    rig.tick(0.15)  # 250 ms > 200 ms since the heartbeat
    frames = rig.log.wait_count(emcy, 1)
    code, register = struct.unpack_from("<HB", frames[0])
    assert (code, register & 0x10) == (0x8130, 0x10)
    assert frames[0][3] == remote
    assert rig.device.nmt_state == NmtState.PRE_OPERATIONAL  # 0x1029 sub1 = 0
    rig.send(0x700 + remote, b"\x05")
    frames = rig.log.wait_count(emcy, 2)
    assert frames[1] == bytes(8)  # error reset
    assert rig.device.get_value(0x1001) == 0


def test_consumer_behaviour_stopped(rig: Rig) -> None:
    remote = 0x21
    assert rig.download(0x1029, 1, b"\x02") is None
    assert rig.write_u32(0x1016, 2, (remote << 16) | 100) is None
    rig.send(0x700 + remote, b"\x7f")
    wait_until(lambda: rig.device.heartbeat_consumer.remote_state(remote) == 0x7F)
    rig.tick(0.2)
    wait_until(lambda: rig.device.nmt_state == NmtState.STOPPED)


def test_consumer_entries_validated(rig: Rig) -> None:
    assert rig.write_u32(0x1016, 1, (0x30 << 16) | 100) is None
    assert rig.write_u32(0x1016, 2, (0x30 << 16) | 300) == 0x06040043  # same node twice
    assert rig.write_u32(0x1016, 2, (0x30 << 16) | 0) is None  # disabled entry is fine
    assert rig.write_u32(0x1016, 2, (0x90 << 16) | 100) == 0x06090030  # node-ID > 127


def test_bus_frames_do_not_disturb_heartbeat(rig: Rig) -> None:
    rig.send(0x700 + NODE_ID, b"\x05")  # someone using our COB-ID
    rig.network.bus.send(can.Message(arbitration_id=0x000, is_remote_frame=True))
    rig.tick(1.0)
    assert rig.log.wait_count(HB, 2)[-1] == b"\x7f"
