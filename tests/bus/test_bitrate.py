"""Bit lengths of CAN frames: worst case, exact stuffing, bad input."""

from __future__ import annotations

import random

import pytest

from sva.bus.bitrate import frame_bits, frame_time, stuff_count


def test_worst_case_lengths_are_the_textbook_figures() -> None:
    # Davis et al.: 47 + 8n + floor((34 + 8n - 1) / 4) for standard frames (3-bit IFS incl.)
    assert frame_bits(0x181, 8) == 135
    assert frame_bits(0x181, 0) == 55
    assert frame_bits(0x181, 8, extended=True) == 160


def test_exact_stuffing_of_alternating_data_needs_few_stuff_bits() -> None:
    assert frame_bits(0x2AA, 8, bytes([0x55] * 8)) < frame_bits(0x2AA, 8, bytes(8))
    assert 111 <= frame_bits(0x2AA, 8, bytes([0x55] * 8)) <= 115


def test_stuff_bits_count_towards_the_next_run() -> None:
    # 0 0 0 0 0 | stuff 1 | 1 1 1 1 -> the stuff bit and four ones make a run of five
    assert stuff_count([0] * 5 + [1] * 4) == 2
    assert stuff_count([0] * 4 + [1] * 4) == 0


def test_exact_never_exceeds_the_worst_case() -> None:
    rng = random.Random(20261216)
    for _ in range(500):
        extended = rng.random() < 0.3
        can_id = rng.randrange(1 << (29 if extended else 11))
        dlc = rng.randrange(9)
        data = bytes(rng.randrange(256) for _ in range(dlc))
        exact = frame_bits(can_id, dlc, data, extended)
        assert (34 if not extended else 54) + 8 * dlc + 13 <= exact
        assert exact <= frame_bits(can_id, dlc, None, extended)


@pytest.mark.parametrize(("can_id", "dlc", "data", "extended"), [
    (0x800, 0, None, False), (-1, 0, None, False), (1 << 29, 0, None, True),
    (0x100, 9, None, False), (0x100, 2, b"\x00", False),
])
def test_bad_frames_are_refused(can_id: int, dlc: int, data: bytes | None,
                                extended: bool) -> None:
    with pytest.raises(ValueError):
        frame_bits(can_id, dlc, data, extended)


def test_frame_time_at_50_kbit() -> None:
    assert frame_time(0x181, 8, bitrate=50_000) == pytest.approx(135 / 50_000)
    with pytest.raises(ValueError):
        frame_time(0x181, 8, bitrate=0)
