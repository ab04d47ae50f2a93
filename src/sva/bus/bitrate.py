"""Bits on the wire of a classical CAN frame (ISO 11898-1), bit stuffing included.

A frame's time on the line is ``frame_bits(...) / bitrate``. The stuffed part of a frame runs
from the start-of-frame bit to the end of the CRC sequence: after five equal bits the
transmitter inserts one complementary bit, which counts towards the next run. The CRC
delimiter, ACK field and end-of-frame (10 bits) are never stuffed; the 3 bits of interframe
space are counted too, because the next frame cannot start before they have passed.
"""

from __future__ import annotations

#: CRC delimiter (1), ACK slot and delimiter (2), end of frame (7): not stuffed.
_TAIL_BITS = 10
#: Interframe space: the intermission the line stays recessive between two frames.
INTERFRAME_BITS = 3
#: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (0x4599), in binary: it is no OD index.
_CRC15_POLY = 0b100_0101_1001_1001
_CRC15_MASK = (1 << 15) - 1


def _header_bits(arbitration_id: int, dlc: int, extended: bool, remote: bool = False
                 ) -> list[int]:
    """SOF, arbitration and control fields, most significant bit first."""
    rtr = 1 if remote else 0  # recessive in a remote frame: why a data frame wins arbitration
    bits = [0]  # SOF, dominant
    if extended:
        bits += _msb(arbitration_id >> 18, 11)
        bits += [1, 1]  # SRR, IDE (recessive)
        bits += _msb(arbitration_id & 0x3FFFF, 18)
        bits += [rtr, 0, 0]  # RTR, r1, r0
    else:
        bits += _msb(arbitration_id, 11)
        bits += [rtr, 0, 0]  # RTR, IDE (standard), r0
    return bits + _msb(dlc, 4)


def _msb(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits: list[int]) -> int:
    """The CAN CRC-15 of ``bits`` (SOF to the end of the data field)."""
    crc = 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & _CRC15_MASK
        if nxt:
            crc ^= _CRC15_POLY
    return crc


def stuff_count(bits: list[int]) -> int:
    """How many stuff bits a transmitter inserts into ``bits``."""
    count = 0
    run = 0
    last = -1
    for bit in bits:
        if bit == last:
            run += 1
        else:
            last, run = bit, 1
        if run == 5:
            count += 1
            last, run = 1 - bit, 1  # the stuff bit starts the next run
    return count


def frame_bits(arbitration_id: int, dlc: int, data: bytes | None = None,
               extended: bool = False, *, remote: bool = False) -> int:
    """Bits a classical CAN frame occupies on the line, with 3 bits of interframe space.

    With ``data`` the stuff bits are counted exactly (the CRC is computed); without it the
    worst case is assumed (a stuff bit after every 4 bits of the stuffed region after the
    first), so the result is an upper bound for any payload of ``dlc`` bytes.

    A ``remote`` frame (a remote transmission request) has no data field: its DLC is the
    length it asks for, and its stuff bits are always counted exactly (nothing is unknown).

    :raises ValueError: for an identifier out of its 11 (29) bits, a DLC out of 0..8, data
        whose length is not the DLC, or data in a remote frame.
    """
    limit = 1 << (29 if extended else 11)
    if isinstance(arbitration_id, bool) or not 0 <= arbitration_id < limit:
        raise ValueError(f"arbitration ID 0x{arbitration_id:X} out of range for a "
                         f"{'29' if extended else '11'}-bit identifier")
    if isinstance(dlc, bool) or not 0 <= dlc <= 8:
        raise ValueError(f"DLC must be 0..8 for a classical CAN frame, not {dlc}")
    if remote:
        if data:
            raise ValueError(f"a remote frame carries no data, not {len(data)} bytes")
        data = b""  # no data field: nothing unknown, so the stuffing is counted exactly
    elif data is not None and len(data) != dlc:
        raise ValueError(f"{len(data)} data bytes for a DLC of {dlc}")
    header = _header_bits(arbitration_id, dlc, extended, remote)
    stuffed_len = len(header) + (0 if remote else 8 * dlc) + 15
    if data is None:
        stuff = (stuffed_len - 1) // 4
    else:
        bits = header + [b for byte in data for b in _msb(byte, 8)]
        bits += _msb(crc15(bits), 15)
        stuff = stuff_count(bits)
    return stuffed_len + stuff + _TAIL_BITS + INTERFRAME_BITS


def frame_time(arbitration_id: int, dlc: int, data: bytes | None = None,
               extended: bool = False, *, bitrate: int, remote: bool = False) -> float:
    """Seconds the frame holds a line at ``bitrate`` bit/s (:func:`frame_bits` / bitrate)."""
    if bitrate <= 0:
        raise ValueError(f"bit rate must be > 0, not {bitrate}")
    return frame_bits(arbitration_id, dlc, data, extended, remote=remote) / bitrate
