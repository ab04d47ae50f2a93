"""Bit lengths of classical CAN data frames (ISO 11898-1), with bit stuffing.

The time a frame holds the line is its bit count divided by the bit rate; the bus load of a
stream of frames is the sum of those times per second. :func:`frame_bits` counts a data
frame from start-of-frame to the end of the 3-bit intermission (the shortest gap before the
next frame may start), so that back-to-back frames add up to the time the line is busy.

Bit stuffing: from start-of-frame to the end of the CRC sequence, after five equal bits the
transmitter inserts one of the opposite level (which counts towards the next run). With the
frame's data given the stuffing is counted exactly (the CRC-15 computed as the controller
does); without it, the worst case of Davis et al. (2007), ``floor((g + 8 n - 1) / 4)`` stuff
bits for ``g`` stuffable header bits and ``n`` data bytes.
"""

from __future__ import annotations

#: Stuffable bits before the data field plus the CRC sequence: standard / extended frame.
#: Standard: SOF 1, identifier 11, RTR 1, IDE 1, r0 1, DLC 4 (19) + CRC 15.
#: Extended: SOF 1, base ID 11, SRR 1, IDE 1, ID extension 18, RTR 1, r1 r0 2, DLC 4 (39) + 15.
_STUFFED_OVERHEAD = {False: 34, True: 54}
#: Never stuffed: CRC delimiter 1, ACK slot and delimiter 2, end of frame 7, intermission 3.
_FIXED_TAIL = 13
#: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (ISO 11898-1), the x^15 term implied.
_CRC15_POLY = sum(1 << k for k in (14, 10, 8, 7, 4, 3, 0))
_MAX_DLC = 8
_STUFF_RUN = 5
_CRC15_MASK = (1 << 15) - 1


def _check(arbitration_id: int, dlc: int, data: bytes | None, extended: bool) -> None:
    limit = 1 << (29 if extended else 11)
    if not 0 <= arbitration_id < limit:
        raise ValueError(f"identifier 0x{arbitration_id:X} does not fit a "
                         f"{'29' if extended else '11'}-bit frame")
    if not 0 <= dlc <= _MAX_DLC:
        raise ValueError(f"DLC {dlc} is not a classical CAN data length (0..8)")
    if data is not None and len(data) != dlc:
        raise ValueError(f"{len(data)} data bytes for DLC {dlc}")


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def _crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & _CRC15_MASK
        if feedback:
            crc ^= _CRC15_POLY
    return crc


def _header_bits(arbitration_id: int, dlc: int, extended: bool) -> list[int]:
    """SOF to DLC of a data frame (dominant = 0)."""
    if extended:
        base, ext = arbitration_id >> 18, arbitration_id & 0x3FFFF
        # SRR and IDE recessive, RTR (data frame), r1 and r0 dominant
        return [0, *_bits(base, 11), 1, 1, *_bits(ext, 18), 0, 0, 0, *_bits(dlc, 4)]
    # RTR (data frame), IDE (standard) and r0 dominant
    return [0, *_bits(arbitration_id, 11), 0, 0, 0, *_bits(dlc, 4)]


def stuff_bit_count(bits: list[int]) -> int:
    """The stuff bits a transmitter inserts into ``bits`` (a stuffed region of a frame)."""
    count = 0
    run_level, run = -1, 0
    for bit in bits:
        if bit == run_level:
            run += 1
        else:
            run_level, run = bit, 1
        if run == _STUFF_RUN:
            count += 1
            # the stuff bit is of the opposite level and starts the next run
            run_level, run = 1 - bit, 1
    return count


def frame_bits(arbitration_id: int, dlc: int, data: bytes | None = None,
               extended: bool = False) -> int:
    """Bits a classical CAN data frame takes on the line, intermission included.

    Exact stuffing when ``data`` is given (its length must be ``dlc``), the worst case
    otherwise. A standard 8-byte frame is 111 bits unstuffed and 135 at worst.
    """
    _check(arbitration_id, dlc, data, extended)
    overhead = _STUFFED_OVERHEAD[extended]
    stuffed_region = overhead + 8 * dlc
    if data is None:
        stuffing = (stuffed_region - 1) // 4
    else:
        bits = _header_bits(arbitration_id, dlc, extended)
        for byte in data:
            bits.extend(_bits(byte, 8))
        bits.extend(_bits(_crc15(bits), 15))
        stuffing = stuff_bit_count(bits)
    return stuffed_region + stuffing + _FIXED_TAIL


def frame_time(arbitration_id: int, dlc: int, data: bytes | None = None,
               extended: bool = False, *, bitrate: int) -> float:
    """Seconds the frame holds a line at ``bitrate`` bit/s."""
    if bitrate <= 0:
        raise ValueError(f"bit rate must be > 0, not {bitrate}")
    return frame_bits(arbitration_id, dlc, data, extended) / bitrate
