"""Bit lengths of CAN frames (sva.bus.bitrate): worst case, exact stuffing, CRC, bad input."""

from __future__ import annotations

import random

import pytest

from sva.bus.bitrate import crc15, frame_bits, frame_time, stuff_count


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


def test_a_remote_frame_has_no_data_field() -> None:
    # 19 header bits (SOF, 11-bit ID, RTR, IDE, r0, DLC) + CRC 15 = 34 stuffed, + 13 unstuffed
    for can_id in (0x000, 0x181, 0x2AA, 0x7FF):
        remote = frame_bits(can_id, 8, remote=True)
        assert 47 <= remote <= 47 + (34 - 1) // 4
        # the DLC it asks for costs no data bits: 8 bytes of data cost at least 64 more
        assert frame_bits(can_id, 8, bytes(8)) >= remote + 64 - 4
    # 39 header bits of an extended frame + CRC 15 = 54 stuffed
    assert 67 <= frame_bits(0x1ABCDEF, 4, extended=True, remote=True) <= 67 + (54 - 1) // 4


def test_a_remote_frame_differs_from_the_data_frame_only_in_its_rtr_bit() -> None:
    # DLC 0: the same bits but RTR recessive; the stuffing may differ by a bit or two
    for can_id in (0x181, 0x2AA, 0x701):
        assert abs(frame_bits(can_id, 0, remote=True) - frame_bits(can_id, 0, b"")) <= 2


def test_a_remote_frame_with_data_is_refused() -> None:
    with pytest.raises(ValueError, match="remote frame carries no data"):
        frame_bits(0x181, 1, b"\x00", remote=True)
    assert frame_time(0x181, 8, bitrate=50_000, remote=True) == frame_bits(
        0x181, 8, remote=True) / 50_000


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
