"""The CAN line model (sva.bus.wiretime) and its bit counts (sva.bus.bitrate), on a fake clock."""

from __future__ import annotations

import pytest

from sva.bus.bitrate import crc15, frame_bits, stuff_count
from sva.bus.wiretime import Line, cob_class

RATE = 50_000


# -- frame bits ---------------------------------------------------------------------------------
def test_worst_case_bits_of_standard_and_extended_frames() -> None:
    # The textbook bounds: 8n + 47 + floor((34 + 8n - 1) / 4) standard, 8n + 67 + ... extended
    # (interframe space included).
    for n in range(9):
        assert frame_bits(0x123, n) == 8 * n + 47 + (34 + 8 * n - 1) // 4
        assert frame_bits(0x123, n, extended=True) == 8 * n + 67 + (54 + 8 * n - 1) // 4
    assert frame_bits(0x7FF, 8) == 135


def test_exact_stuffing_lies_between_the_unstuffed_and_the_worst_case() -> None:
    for can_id, data in ((0x000, b"\x00" * 8), (0x7FF, b"\xff" * 8), (0x555, b"\x55" * 8),
                         (0x1A0, bytes(range(8))), (0x700, b"\x05")):
        exact = frame_bits(can_id, len(data), data)
        assert 47 + 8 * len(data) <= exact <= frame_bits(can_id, len(data))
    # All zeros: a stuff bit after every 4 bits of the long dominant runs.
    assert frame_bits(0x000, 8, b"\x00" * 8) > frame_bits(0x555, 8, b"\x55" * 8)
    # Alternating bits need no stuffing in the data; the frame is then near the minimum.
    assert frame_bits(0x555, 8, b"\x55" * 8) <= 47 + 64 + 4


def test_stuff_count_counts_the_stuff_bit_in_the_next_run() -> None:
    assert stuff_count([0] * 5) == 1
    assert stuff_count([0] * 9) == 1  # 00000 (1) 0000: the stuff bit breaks the run
    assert stuff_count([0] * 10) == 2  # ... and the fifth zero after it needs another
    assert stuff_count([0, 0, 0, 0, 0, 1, 1, 1, 1]) == 2  # the stuffed 1 starts a run of 5
    assert stuff_count([0, 1] * 10) == 0


def test_crc15_of_a_known_vector() -> None:
    # CRC-15/CAN of the ASCII "123456789" is 0x059E (the catalogue check value).
    bits = [(byte >> (7 - i)) & 1 for byte in b"123456789" for i in range(8)]
    assert crc15(bits) == 0x059E


@pytest.mark.parametrize("args", [(0x800, 0, None, False), (-1, 0, None, False),
                                  (1 << 29, 0, None, True), (0x100, 9, None, False),
                                  (0x100, 2, b"\x00", False)])
def test_impossible_frames_are_refused(args: tuple[int, int, bytes | None, bool]) -> None:
    with pytest.raises(ValueError):
        frame_bits(*args)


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


def test_lowest_identifier_wins_when_the_line_goes_idle() -> None:
    line = Line(RATE)
    line.submit("a", 0x700, 1, None, 0.0)  # takes the idle line at once
    line.submit("b", 0x581, 8, None, 0.0001)
    line.submit("c", 0x181, 8, None, 0.0002)
    line.submit("d", 0x000, 2, None, 0.0003)
    order = [d.can_id for d in line.advance(1.0)]
    assert order == [0x700, 0x000, 0x181, 0x581]


def test_a_sender_queue_is_fifo_and_only_its_head_competes() -> None:
    line = Line(RATE)
    line.submit("busy", 0x100, 0, None, 0.0)
    line.submit("a", 0x600, 8, None, 0.0)
    line.submit("a", 0x080, 8, None, 0.0)  # behind 0x600 in its own queue
    line.submit("b", 0x300, 8, None, 0.0)
    order = [d.can_id for d in line.advance(1.0)]
    assert order == [0x100, 0x300, 0x600, 0x080]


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
