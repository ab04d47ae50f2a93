"""Exceptions of the CANopen device and the CiA 301 SDO abort codes."""

from __future__ import annotations

from enum import IntEnum

from canopen.sdo.exceptions import SdoAbortedError


class AbortCode(IntEnum):
    """SDO abort codes (CiA 301, table "SDO abort codes")."""

    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    INVALID_COMMAND = 0x05040001
    INVALID_BLOCK_SIZE = 0x05040002
    INVALID_SEQUENCE = 0x05040003
    CRC_ERROR = 0x05040004
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    READ_WRITE_ONLY = 0x06010001
    WRITE_READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    NOT_MAPPABLE = 0x06040041
    PDO_LENGTH_EXCEEDED = 0x06040042
    PARAMETER_INCOMPATIBLE = 0x06040043
    HARDWARE_ERROR = 0x06060000
    TYPE_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    INVALID_VALUE = 0x06090030
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    GENERAL_ERROR = 0x08000000
    DATA_NOT_STORED = 0x08000020
    DATA_LOCAL_CONTROL = 0x08000021
    DATA_DEVICE_STATE = 0x08000022
    NO_DATA = 0x08000024


class NodeError(Exception):
    """Base class of every error raised by :mod:`sva.node`."""


class ObjectDictionaryError(NodeError):
    """The EDS or the object dictionary built from it is not usable."""


class SdoAbort(NodeError, SdoAbortedError):
    """A request on the object dictionary is refused with a CiA 301 abort code.

    It derives from :class:`canopen.SdoAbortedError` too, so that canopen's SDO server
    answers it with an abort frame carrying :attr:`code`.
    """

    def __init__(self, code: int, reason: str = "") -> None:
        SdoAbortedError.__init__(self, int(code))
        self.code = int(code)
        self.reason = reason

    def __str__(self) -> str:
        try:
            name = AbortCode(self.code).name
        except ValueError:
            name = "unknown"
        text = f"abort 0x{self.code:08X} ({name})"
        return f"{text}: {self.reason}" if self.reason else text
