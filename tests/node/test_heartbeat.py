"""Heartbeat producer (0x1017) and consumer (0x1016)."""

from __future__ import annotations

import itertools
import struct
import threading
import time

import can
import pytest

from sva.node.heartbeat import (
    RECEIVE_LAG,
    RECEIVE_STALL_LIMIT,
    HeartbeatConsumer,
    ReceiveWatch,
    frame_receive_time,
)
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


# -- the consumer a SIIS master can rely on (issue 9, item 5) ----------------------------------
class _Clocks:
    """The receive thread's monotonic clock and the frames' wall clock, moved together."""

    def __init__(self) -> None:
        self.mono = 50.0
        self.wall = 1_700_000_000.0

    def advance(self, seconds: float) -> None:
        self.mono += seconds
        self.wall += seconds


def _late_loop_run(fixed: bool) -> list[int]:
    """A producer beating every 100 ms (consumer time 150 ms), on time all along; the receive
    thread hands the frame of t=0.1 over only at t=0.19 (it was starved), while the loop runs
    its timers at t=0.17. Returns the timeouts the consumer declared.

    ``fixed`` False plays the consumer as it was: the frame stamped at its handover, the
    receive thread's lag ignored."""
    clocks = _Clocks()
    watch = ReceiveWatch(clock=lambda: clocks.mono, wall=lambda: clocks.wall)
    lost: list[int] = []
    consumer = HeartbeatConsumer(lost.append, lambda _n: None)
    remote = 0x30
    consumer.configure([(remote << 16) | 150])
    start_mono, start_wall = clocks.mono, clocks.wall

    def hand_over(sent_at: float) -> None:
        msg = can.Message(arbitration_id=0x700 + remote, data=[0x05],
                          timestamp=start_wall + sent_at, is_extended_id=False)
        watch.on_receive(msg)
        stamp = frame_receive_time(msg.timestamp, clocks.mono, clocks.wall) if fixed \
            else clocks.mono
        consumer.on_heartbeat(msg.arbitration_id, bytes(msg.data), stamp)

    def loop_at(t: float) -> None:
        clocks.mono, clocks.wall = start_mono + t, start_wall + t
        consumer.process(clocks.mono, receive_current=watch.current() if fixed else True)

    hand_over(0.0)  # on time
    loop_at(0.17)  # the frame of 0.1 is still queued behind the starved receive thread
    clocks.mono, clocks.wall = start_mono + 0.19, start_wall + 0.19
    hand_over(0.1)
    for t in (0.2, 0.21, 0.23):  # the receive thread is current again (empty receives)
        clocks.mono, clocks.wall = start_mono + t, start_wall + t
        watch.on_receive(None)
        consumer.process(clocks.mono, receive_current=watch.current())
    assert lost == ([] if fixed else [remote]), lost
    # The producer really dies after its frame of 0.2 (handed over on time).
    clocks.mono, clocks.wall = start_mono + 0.2, start_wall + 0.2
    hand_over(0.2)
    for step in range(1, 30):
        t = 0.2 + step * 0.01
        clocks.mono, clocks.wall = start_mono + t, start_wall + t
        watch.on_receive(None)
        consumer.process(clocks.mono, receive_current=watch.current())
        if len(lost) == (1 if fixed else 2):
            assert t == pytest.approx(0.36)  # 150 ms after the frame of 0.2, not later
            break
    return lost


def test_late_receive_thread_gave_a_false_timeout_before_the_fix() -> None:
    assert _late_loop_run(fixed=False) == [0x30, 0x30]  # one false, one true


def test_late_receive_thread_gives_no_false_timeout() -> None:
    assert _late_loop_run(fixed=True) == [0x30]  # only the true one


def test_receive_stall_does_not_hide_a_dead_producer_for_ever() -> None:
    lost: list[int] = []
    consumer = HeartbeatConsumer(lost.append, lambda _n: None)
    consumer.configure([(0x31 << 16) | 100])
    consumer.on_heartbeat(0x731, b"\x05", 10.0)
    consumer.process(10.2, receive_current=False)
    assert lost == [] and consumer.deferred == 1
    consumer.process(10.1 + RECEIVE_STALL_LIMIT + 0.01, receive_current=False)
    assert lost == [0x31]


def test_receive_watch_and_frame_time() -> None:
    clocks = _Clocks()
    watch = ReceiveWatch(clock=lambda: clocks.mono, wall=lambda: clocks.wall)
    assert watch.current()
    clocks.advance(RECEIVE_LAG * 2)
    assert not watch.current()  # nothing from the receive thread for a while
    old = can.Message(arbitration_id=0x701, data=[5], timestamp=clocks.wall - 0.2)
    watch.on_receive(old)
    assert not watch.current()  # it handed over a frame 200 ms old: behind
    watch.on_receive(can.Message(arbitration_id=0x701, data=[5], timestamp=clocks.wall))
    assert watch.current()
    assert frame_receive_time(99.8, 10.0, 100.0) == pytest.approx(9.8)
    assert frame_receive_time(200.0, 10.0, 100.0) == 10.0  # from the future: handover time
    assert frame_receive_time(0.0, 10.0, 100.0) == 10.0  # another epoch: handover time


def test_timeout_is_measured_from_the_frames_receive_time(rig: Rig) -> None:
    """A heartbeat handed over 80 ms after the bus received it: the timeout counts from the
    receive time (the frame's timestamp), not from the handover."""
    remote = 0x22
    assert rig.write_u32(0x1016, 3, (remote << 16) | 200) is None
    emcy = 0x80 + NODE_ID
    before = rig.device.stats.frames_received
    late = can.Message(arbitration_id=0x700 + remote, data=[0x05], is_extended_id=False,
                       timestamp=time.time() - 0.08)
    rig.device.listener.on_message_received(late)  # as the Notifier would hand it over
    wait_until(lambda: rig.device.stats.frames_received > before)
    rig.tick(0.15)  # 230 ms after the frame was received: over 200 ms
    code = struct.unpack_from("<H", rig.log.wait_count(emcy, 1)[0])[0]
    assert code == 0x8130


def test_boot_up_of_an_active_producer_raises_remote_reset(rig: Rig) -> None:
    remote = 0x23
    assert rig.write_u32(0x1016, 8, (remote << 16) | 500) is None  # the 8th entry
    emcy = 0x80 + NODE_ID
    rig.send(0x700 + remote, b"\x00")  # boot-up of an unknown producer: no EMCY, not armed
    rig.send(0x700 + remote, b"\x7f")
    wait_until(lambda: rig.device.heartbeat_consumer.remote_state(remote) == 0x7F)
    assert rig.log.data(emcy) == []
    rig.send(0x700 + remote, b"\x00")  # it reset
    frames = rig.log.wait_count(emcy, 1)
    code, register = struct.unpack_from("<HB", frames[0])
    assert (code, register & 0x10, frames[0][3], frames[0][4]) == (0x8130, 0x10, remote, 0x40)
    rig.tick(1.0)  # unknown after the boot-up: no timeout either
    assert rig.device.nmt_state == NmtState.PRE_OPERATIONAL
    rig.send(0x700 + remote, b"\x7f")
    frames = rig.log.wait_count(emcy, 2)
    assert frames[1] == bytes(8)  # its next heartbeat clears the error
    assert len(rig.log.data(emcy)) == 2


def test_eight_consumer_entries(rig: Rig) -> None:
    assert rig.upload(0x1016, 0) == b"\x08"
    for sub in range(1, 9):
        assert rig.write_u32(0x1016, sub, ((0x40 + sub) << 16) | 300) is None
    assert rig.write_u32(0x1016, 8, (0x41 << 16) | 300) == 0x06040043  # node 0x41 twice
    for sub in range(1, 9):
        rig.send(0x740 + sub, b"\x05")
    consumer = rig.device.heartbeat_consumer
    wait_until(lambda: all(consumer.remote_state(0x40 + s) == 5 for s in range(1, 9)))
    rig.tick(0.31)
    emcy = rig.log.wait_count(0x80 + NODE_ID, 1)
    assert struct.unpack_from("<H", emcy[0])[0] == 0x8130
    assert all(consumer.timed_out(0x40 + s) for s in range(1, 9))


def test_receive_watch_calls_back_once_caught_up() -> None:
    clocks = _Clocks()
    calls: list[float] = []
    watch = ReceiveWatch(clock=lambda: clocks.mono, wall=lambda: clocks.wall,
                         on_caught_up=lambda: calls.append(clocks.mono))
    watch.on_receive(None)
    assert calls == []  # nobody waits
    clocks.advance(0.1)
    watch.wait_for_catch_up()
    watch.on_receive(can.Message(arbitration_id=0x701, data=[5], timestamp=clocks.wall - 0.09))
    assert calls == []  # still behind
    watch.on_receive(None)
    watch.on_receive(None)
    assert calls == [clocks.mono]  # once
