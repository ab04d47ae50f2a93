"""Program control codes (CiA 302-3 objects 0x1F51, 0x1F57, as CiA 443 devices use them).

* 0x1F51 sub 1 (U8 rw): written, a :class:`ProgramCommand`; read, a :class:`ProgramStatus`;
* 0x1F57 sub 1 (U32 ro): flash status, bit 0 = programming in progress, bits 1-7 a
  :class:`FlashError` (:func:`flash_status`).

Sources: Zephyr ``modules/canopennode/canopen_program.c`` and the TR-Electronic CM-36 manual
section 7.19 (see ``../shared/reference/siis-services.md`` section 4).
"""

from __future__ import annotations

from enum import IntEnum


class ProgramCommand(IntEnum):
    """Values a master writes to 0x1F51 sub 1."""

    STOP = 0
    START = 1
    RESET = 2
    CLEAR = 3


class ProgramStatus(IntEnum):
    """Values 0x1F51 sub 1 reads."""

    STOPPED = 0
    STARTED = 1
    NO_PROGRAM = 3  # cleared: no valid program in the flash


class FlashError(IntEnum):
    """Bits 1-7 of 0x1F57 sub 1."""

    OK = 0
    NO_VALID_PROGRAM = 1
    DATA_FORMAT_UNKNOWN = 2
    DATA_FORMAT_ERROR = 3
    NOT_CLEARED = 4
    WRITE_ERROR = 5
    ADDRESS_ERROR = 6
    SECURED = 7
    UNSPECIFIED = 63


#: Bit 0 of 0x1F57 sub 1: programming in progress.
FLASH_BUSY = 0x01


def flash_status(error: FlashError, *, busy: bool = False) -> int:
    """The 0x1F57 sub 1 value of ``error`` (and the busy bit)."""
    return (int(error) << 1) | (FLASH_BUSY if busy else 0)


def flash_error(status: int) -> FlashError | int:
    """The error code in a 0x1F57 sub 1 value (an int if it is not a known code)."""
    code = (status >> 1) & 0x7F
    try:
        return FlashError(code)
    except ValueError:
        return code
