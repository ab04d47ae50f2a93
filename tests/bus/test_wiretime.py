"""The CAN line model (sva.bus.wiretime), on a fake clock (its bit counts: test_bitrate)."""

from __future__ import annotations

import http.client
import json
import signal
from collections.abc import Callable
from urllib.parse import urlsplit

import can
import pytest

from cli.toolproc import HubProcess
from sva.bus import Hub, open_bus
from sva.bus.bitrate import frame_bits
from sva.bus.wiretime import Line, arbitration_key, cob_class
from sva.cli import svahub

from .conftest import drain

RATE = 50_000


# -- the line -----------------------------------------------------------------------------------
def _t(can_id: int, dlc: int = 8) -> float:
    return frame_bits(can_id, dlc) / RATE


def test_a_frame_takes_its_wire_time_and_arrives_at_its_end() -> None:
    line = Line(RATE)
    data = bytes(8)
    assert line.submit("a", 0x181, 8, data, 10.0, frame="f")
    assert line.advance(10.001) == []  # still on the wire
    end = line.next_event()
    assert end == pytest.approx(10.0 + frame_bits(0x181, 8, data) / RATE)
    [d] = line.advance(end)
    assert (d.frame, d.sender, d.can_id, d.start, d.end) == ("f", "a", 0x181, 10.0, end)
    assert d.latency == pytest.approx(end - 10.0)
    assert line.next_event() is None


def test_a_remote_request_takes_the_time_of_a_frame_without_data() -> None:
    # a TPDO's RTR asks for 8 bytes but carries none: about 47-55 bits, not a data frame's 135
    line = Line(RATE)
    assert line.submit("m", 0x281, 8, None, 0.0, remote=True)
    end = line.next_event()
    assert end == pytest.approx(frame_bits(0x281, 8, remote=True) / RATE)
    assert end < frame_bits(0x281, 8, bytes(8)) / RATE / 2


def test_lowest_identifier_wins_when_the_line_goes_idle() -> None:
    line = Line(RATE)
    line.submit("a", 0x700, 1, None, 0.0)  # takes the idle line at once
    line.submit("b", 0x581, 8, None, 0.0001)
    line.submit("c", 0x181, 8, None, 0.0002)
    line.submit("d", 0x000, 2, None, 0.0003)
    order = [d.can_id for d in line.advance(1.0)]
    assert order == [0x700, 0x000, 0x181, 0x581]


def test_each_identifier_of_a_sender_has_its_own_buffer_and_arbitrates() -> None:
    line = Line(RATE)
    line.submit("busy", 0x100, 0, None, 0.0)  # on the wire at once
    line.submit("a", 0x600, 8, None, 0.0)
    line.submit("a", 0x080, 8, None, 0.0)  # not behind 0x600: a buffer of its own
    line.submit("b", 0x300, 8, None, 0.0)
    line.submit("a", 0x600, 7, None, 0.0)  # behind the first 0x600: same COB-ID, in order
    done = line.advance(1.0)
    assert [(d.can_id, d.sender) for d in done] == [
        (0x100, "busy"), (0x080, "a"), (0x300, "b"), (0x600, "a"), (0x600, "a")]
    assert done[3].end - done[3].start == pytest.approx(_t(0x600, 8))
    assert done[4].end - done[4].start == pytest.approx(_t(0x600, 7))


def test_arbitration_compares_base_identifier_then_ide_then_rtr() -> None:
    assert arbitration_key(0x100) < arbitration_key(0x100, remote=True)
    assert arbitration_key(0x100, remote=True) < arbitration_key(0x100 << 18, extended=True)
    assert arbitration_key(0x0FF << 18 | 0x3FFFF, extended=True) < arbitration_key(0x100)
    line = Line(RATE)
    line.submit("busy", 0x000, 0, None, 0.0)
    line.submit("a", 0x100 << 18, 0, None, 0.0, extended=True)
    line.submit("b", 0x100, 0, None, 0.0, remote=True)
    line.submit("c", 0x100, 0, None, 0.0)
    assert [d.sender for d in line.advance(1.0)] == ["busy", "c", "b", "a"]


def test_nodes_behind_one_client_offering_a_burst_lose_nothing() -> None:
    """Twelve nodes in one process (one hub client, as svanode --node-id 1-12) offer their
    timer frames in the same loop step, every second (heartbeat, TPDO1..3: 48 frames, some
    125 ms of a 50 kbit/s line), and TPDO1 every 80 ms while moving (about the 204 frames/s
    bench_field measured on the modelled line, 12 nodes moving): the line carries it all,
    in priority order, with the low-priority frames late, and drops nothing."""
    line = Line(RATE, window=1.0)
    now, delivered = 0.0, []
    for step in range(500):  # 5 s of 10 ms steps
        now = step * 0.01
        for node in range(1, 13):
            if step % 100 == 0:
                for base in (0x700, 0x380, 0x280):
                    assert line.submit("nodeset", base + node, 8 if base != 0x700 else 1,
                                       None, now)
            if step % 8 == 0:  # TPDO1 of each node every 80 ms (a valve moving)
                assert line.submit("nodeset", 0x180 + node, 8, None, now)
        delivered += line.advance(now)
    st = line.stats(now)
    assert st.dropped == 0
    assert 0.4 < st.load < 0.7  # a busy line, not an overloaded one
    first_second = [d for d in delivered if d.queued == 0.0]
    assert first_second[0].can_id == 0x701  # it found the line idle
    assert [d.can_id for d in first_second][1:13] == [0x181 + n for n in range(12)]
    heartbeats = [d.latency for d in delivered if d.can_id >= 0x700]
    assert max(heartbeats) > 36 * _t(0x181)  # behind the burst's 36 frames of higher priority


def test_one_identifier_offered_faster_than_the_line_overflows_alone() -> None:
    line = Line(RATE, queue_limit=8)
    now = 0.0
    for i in range(200):  # 0x181 at 1000 frames/s: about 2.7 times what the line carries
        now = i * 0.001
        line.submit("n", 0x181, 8, None, now)
        if i % 50 == 0:
            assert line.submit("n", 0x701, 1, None, now)  # the heartbeat still gets a place
        line.advance(now)
    st = line.stats(now)
    assert st.dropped > 100 and st.dropped_by_sender == {"n": st.dropped}
    done = line.advance(1.0)
    assert sum(1 for d in done if d.can_id == 0x181) == 9  # on the wire + a full buffer
    with pytest.raises(ValueError):
        Line(RATE, queue_limit=8, sender_limit=4)


def test_a_sender_is_bounded_over_all_its_identifiers() -> None:
    line = Line(RATE, queue_limit=4, sender_limit=10)
    results = [line.submit("spray", 0x100 + i, 0, None, 0.0) for i in range(20)]
    assert results.count(True) == 11  # one on the wire, ten waiting
    assert line.submit("other", 0x7FF, 0, None, 0.0)
    assert line.forget("spray") == 10 and line.queued == 2


def test_a_full_transmit_queue_drops_and_counts() -> None:
    line = Line(RATE, queue_limit=3)
    results = [line.submit("a", 0x181, 8, None, 0.0) for _ in range(6)]
    # One on the wire, three waiting, two refused.
    assert results == [True, True, True, True, False, False]
    assert line.dropped == 2
    assert line.stats(0.0).dropped_by_sender == {"a": 2}
    assert line.submit("b", 0x182, 8, None, 0.0)  # another sender's queue is its own


def test_flooded_line_saturates_and_latency_grows() -> None:
    """One client floods a 50 kbit/s line at 1000 frames/s (about 2.7 times what it carries):
    the measured load saturates near 100 %, frames/s stay at the line's capacity, latency
    grows to the full queue's length and the surplus is dropped."""
    line = Line(RATE, queue_limit=64, window=1.0)
    now = 0.0
    latencies: list[float] = []
    for _ in range(5000):  # 5 s
        line.submit("flood", 0x181, 8, None, now)
        latencies += [d.latency for d in line.advance(now)]
        now += 0.001
    st = line.stats(now)
    assert st.load > 0.98
    capacity = RATE / frame_bits(0x181, 8)
    assert st.frames_per_s == pytest.approx(capacity, rel=0.02)
    assert latencies[-1] > 50 * latencies[0]
    assert latencies[-1] == pytest.approx(64 * _t(0x181), rel=0.05)  # a full queue ahead
    assert st.dropped > 5000 - 5 * capacity - 64 - 10
    lat = st.latency["TPDO1"]
    assert lat.p50 <= lat.p99 <= lat.max
    assert lat.max == pytest.approx(max(latencies))


def test_a_quiet_line_reports_its_load() -> None:
    line = Line(RATE, window=1.0)
    now = 0.0
    for _ in range(100):  # 100 heartbeats/s of 1 byte
        line.submit("n", 0x720, 1, b"\x05", now)
        line.advance(now)
        now += 0.01
    st = line.stats(now)
    expected = 100 * frame_bits(0x720, 1, b"\x05") / RATE
    assert st.load == pytest.approx(expected, rel=0.03)
    assert st.frames_per_s == pytest.approx(100, abs=1)
    assert st.latency["HEARTBEAT"].max == pytest.approx(frame_bits(0x720, 1, b"\x05") / RATE)
    assert "load" in st.line() and st.as_dict()["load_percent"] == round(100 * st.load, 2)


def test_the_clock_must_not_go_back_and_bad_parameters_are_refused() -> None:
    line = Line(RATE)
    line.advance(5.0)
    with pytest.raises(ValueError, match="went back"):
        line.submit("a", 0x100, 0, None, 4.0)
    assert line.queued == 0
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            Line(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Line(RATE, queue_limit=0)


def test_a_sender_that_leaves_loses_its_queue() -> None:
    line = Line(RATE)
    for _ in range(4):
        line.submit("a", 0x181, 8, None, 0.0)
    assert line.forget("a") == 3  # the first is on the wire already
    assert [d.can_id for d in line.advance(1.0)] == [0x181]


@pytest.mark.parametrize(("can_id", "name"), [
    (0x000, "NMT"), (0x080, "SYNC"), (0x0A0, "EMCY"), (0x1A0, "TPDO1"), (0x4A0, "TPDO4"),
    (0x220, "RPDO1"), (0x5A0, "SDO-tx"), (0x620, "SDO-rx"), (0x720, "HEARTBEAT"),
    (0x7E5, "LSS"), (0x100, "other")])
def test_cob_classes(can_id: int, name: str) -> None:
    assert cob_class(can_id) == name


# -- the hub with wire time ---------------------------------------------------------------------
class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_hub_relays_a_frame_when_its_wire_time_has_passed() -> None:
    clock = _Clock()
    hub = Hub(line=Line(RATE), line_clock=clock)
    a, b = hub.open_local_bus(), hub.open_local_bus()
    try:
        a.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
        assert hub.pump_line() == 0 and drain(b) == []  # still on the wire
        clock.now = frame_bits(0x181, 8, bytes(8)) / RATE
        assert hub.pump_line() == 1
        [msg] = drain(b)
        assert (msg.arbitration_id, bytes(msg.data)) == (0x181, bytes(8))
        assert drain(a) == []  # not echoed to its sender
        # Error frames are not modelled: relayed at once.
        a.send(can.Message(is_error_frame=True))
        assert len(drain(b)) == 1
    finally:
        a.shutdown()
        b.shutdown()


def test_a_client_that_leaves_the_hub_loses_its_queued_frames() -> None:
    clock = _Clock()
    hub = Hub(line=Line(RATE), line_clock=clock)
    a, b = hub.open_local_bus(), hub.open_local_bus()
    try:
        for i in range(5):
            a.send(can.Message(arbitration_id=0x181, data=bytes([i]), is_extended_id=False))
        a.shutdown()  # one frame is on the wire, four wait
        clock.now = 1.0
        hub.pump_line()
        assert [bytes(m.data) for m in drain(b)] == [b"\x00"]
        st = hub.line_stats()
        assert st is not None and st.queued == 0 and st.frames == 1
    finally:
        a.shutdown()
        b.shutdown()


def test_a_flooded_hub_line_saturates_with_growing_latency_and_losses() -> None:
    """One client floods the hub's 50 kbit/s line at 1000 frames/s for 5 s (fake clock): the
    other sees the line's capacity, not the flood; the hub's line statistics say why."""
    clock = _Clock()
    hub = Hub(line=Line(RATE, queue_limit=32), line_clock=clock)
    flood, master = hub.open_local_bus(), hub.open_local_bus()
    received = 0
    try:
        for i in range(5000):
            clock.now = i * 0.001
            flood.send(can.Message(arbitration_id=0x181, data=bytes([i & 0xFF] * 8),
                                   is_extended_id=False))
            hub.pump_line()
            received += len(drain(master))
        st = hub.line_stats()
        assert st is not None
        assert st.load > 0.98
        assert received == st.frames  # every frame the line carried reached the other
        # The line's capacity, between the worst-case stuffing and none at all (111 bits).
        assert 5 * RATE / frame_bits(0x181, 8) * 0.98 <= received <= 5 * RATE / 111
        assert received == pytest.approx(5 * RATE / (st.bits / st.frames), rel=0.02)
        assert st.dropped == 5000 - received - st.queued
        lat = st.latency["TPDO1"]
        assert lat.p50 > 30 * 111 / RATE  # a full queue's worth of waiting (32 frames)
        assert st.as_dict()["dropped_by_sender"]  # the flooding client is named
    finally:
        flood.shutdown()
        master.shutdown()


def test_a_running_hub_with_wire_time_relays_and_serves_its_statistics() -> None:
    with Hub(port=0, line=Line(RATE)) as hub:
        a, b = open_bus(hub.url), open_bus(hub.url)
        try:
            a.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
            msg = b.recv(5.0)
            assert msg is not None and msg.arbitration_id == 0x701
            parts = urlsplit(hub.url)
            conn = http.client.HTTPConnection(parts.hostname or "", parts.port, timeout=5.0)
            try:
                conn.request("GET", "/stats")
                doc = json.loads(conn.getresponse().read())
            finally:
                conn.close()
            assert doc["line"]["bitrate"] == RATE and doc["line"]["frames"] >= 1
            assert doc["line"]["latency_ms"]["HEARTBEAT"]["max"] > 0
            assert doc["clients"] == 2
        finally:
            a.shutdown()
            b.shutdown()
    assert Hub().line_stats() is None


def test_svahub_refuses_a_bad_bitrate_or_interval(
        capsys: pytest.CaptureFixture[str], restored_logging: None) -> None:
    for argv in (["--bitrate", "0"], ["--stats-interval", "0"]):
        with pytest.raises(SystemExit) as exc:
            svahub.main(["--port", "0", *argv])
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "bitrate must be a positive integer" in err and "--stats-interval" in err


def test_svahub_with_a_bitrate_logs_the_line_statistics(
        svahub_process: Callable[..., HubProcess]) -> None:
    """``svahub --bitrate 50000 --stats-interval 0.2`` as a child: frames pass, the stats log
    line names the line's load and the frames it carried, SIGTERM ends it with status 0."""
    hub = svahub_process("--port", "0", "--bitrate", "50000", "--stats-interval", "0.2")
    url = hub.url()
    assert url.startswith("ws://127.0.0.1:"), url
    a, b = open_bus(url), open_bus(url)
    try:
        for i in range(3):
            a.send(can.Message(arbitration_id=0x181, data=bytes([i]), is_extended_id=False))
            msg = b.recv(10.0)
            assert msg is not None and bytes(msg.data) == bytes([i])
    finally:
        a.shutdown()
        b.shutdown()
    # a log line written after the frames went through
    text = hub.wait_log("3 frames in", "line 50000 bit/s: load", timeout=15.0)
    assert "dropped" in text and "frames/s" in text
    assert hub.stop(signal.SIGTERM, timeout=15.0) == 0
