"""Exceptions raised by the SVA master (:class:`~sva.master.client.SvaMaster`).

::

    MasterError
     +-- CommandRefused        the actuator refused a command (SDO abort 0x08000022 + 0x2003)
     +-- Timeout               a wait for a state, process data or boot-up ran out (TimeoutError)
     +-- UnexpectedState       the actuator reached a state the wait did not expect (e.g. S11)
     +-- SdoError              an SDO transfer failed: abort code, or no/invalid response
          +-- TestModeRefused  fault injection refused: the device does not run in test mode
"""

from __future__ import annotations

from collections.abc import Iterable

from canopen.sdo import SdoCommunicationError

from sva.profile import REFUSAL_TEXT, Command, Refusal, State

__all__ = [
    "ABORT_DEVICE_STATE",
    "ABORT_LOCAL_CONTROL",
    "CommandRefused",
    "MasterError",
    "SdoError",
    "TestModeRefused",
    "Timeout",
    "UnexpectedState",
    "is_no_answer",
]

#: SDO abort "data cannot be transferred or stored because of the present device state".
ABORT_DEVICE_STATE = 0x08000022
#: SDO abort "... because of local control" (0x2101 sub 1 without --test-mode on the node).
ABORT_LOCAL_CONTROL = 0x08000021


class MasterError(Exception):
    """Base class of the errors of the SVA master."""


class CommandRefused(MasterError):
    """The actuator refused a command; ``reason`` is the device's 0x2003 after the abort.

    :ivar command: the refused command.
    :ivar reason: why (:class:`~sva.profile.Refusal`).
    :ivar text: the human-readable reason (:data:`~sva.profile.REFUSAL_TEXT`), naming the
        state for ``NOT_ALLOWED_IN_STATE`` when it is known.
    :ivar state: the actuator state when the command was refused, if known.
    """

    def __init__(self, command: Command | int, reason: Refusal, text: str | None = None,
                 state: State | None = None) -> None:
        self.command = command
        self.reason = reason
        self.state = state
        if text is None:
            text = REFUSAL_TEXT.get(reason, reason.name)
            if reason == Refusal.NOT_ALLOWED_IN_STATE and state is not None:
                text = f"{text}: {state.name}"
        self.text = text
        name = command.name if isinstance(command, Command) else str(command)
        super().__init__(f"command {name} refused: {self.text} ({reason.name})")


class Timeout(MasterError, TimeoutError):
    """A wait ran out of time (state, process data, heartbeat or boot-up)."""


class UnexpectedState(MasterError):
    """While waiting for ``expected``, the actuator went to ``state`` (e.g. S11 fault)."""

    def __init__(self, state: State, expected: Iterable[State]) -> None:
        self.state = state
        self.expected = frozenset(expected)
        wanted = " or ".join(s.name for s in sorted(self.expected))
        super().__init__(f"actuator went to {state.name} while waiting for {wanted}")


class SdoError(MasterError):
    """An SDO transfer failed.

    :ivar code: the SDO abort code sent by the device, or ``None`` when there was no (or no
        valid) response.
    :ivar index: object index of the transfer.
    :ivar subindex: sub-index of the transfer.
    """

    def __init__(self, message: str, code: int | None = None, index: int = 0,
                 subindex: int = 0) -> None:
        self.code = code
        self.index = index
        self.subindex = subindex
        super().__init__(message)


def is_no_answer(exc: BaseException) -> bool:
    """Whether ``exc`` (an :class:`SdoError`) means the node did not answer at all: canopen's
    SDO response timeout, as opposed to an abort or a malformed answer."""
    if not isinstance(exc, SdoError) or exc.code is not None:
        return False
    cause = exc.__cause__
    return isinstance(cause, SdoCommunicationError) and str(cause).startswith("No SDO response")


class TestModeRefused(SdoError):
    """The device refused fault injection (it was not started with ``--test-mode``)."""

    __test__ = False  # not a pytest test class, despite the name
