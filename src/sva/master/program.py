"""Program control from the master side: start, stop or reset a node's application (0x1F51).

The sequence of a SIIS master (CiA 443: the node powers up in bootloader mode), after the
Zephyr ``canopen_program`` runner: NMT enter PRE-OPERATIONAL unless the node's heartbeat
says it is there already (0x1F51 accepts writes only in PRE-OPERATIONAL; a bootloader sends
no heartbeat, so for it the command is always sent), the 0x1F51 sub 1 write, then for start
and reset the node's boot-up (the device resets into the application), and finally 0x1F51,
0x1F56 (software identification) and 0x1F57 (flash status) read back.

The boot-up is listened for from before the write (canopen's ``wait_for_bootup`` only sees
a boot-up that comes after it was called): by the master's
:class:`~sva.master.watch.HeartbeatWatch`, which counts every heartbeat it gets.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from sva.master.connection import Connection
from sva.master.errors import Timeout
from sva.master.sdo import SdoAccess
from sva.master.watch import HeartbeatWatch
from sva.profile import Cia301, NmtCommand, NmtState
from sva.profile.program import ProgramCommand, ProgramStatus, flash_error

logger = logging.getLogger(__name__)

#: The actions of ``svamaster boot``.
ACTIONS: dict[str, ProgramCommand] = {
    "start": ProgramCommand.START,
    "stop": ProgramCommand.STOP,
    "reset": ProgramCommand.RESET,
}


@dataclass(frozen=True)
class ProgramReport:
    """What a program-control action found and did."""

    node_id: int
    action: str
    before: ProgramStatus | int
    status: ProgramStatus | int
    software_id: int
    flash_status: int
    booted: bool  # a boot-up was seen after the write

    def to_dict(self) -> dict[str, Any]:
        error = flash_error(self.flash_status)
        return {"node_id": self.node_id, "action": self.action,
                "before": _name(self.before), "status": _name(self.status),
                "software_id": f"0x{self.software_id:08X}",
                "flash_status": self.flash_status,
                "flash_error": error.name if hasattr(error, "name") else error,
                "booted": self.booted}

    def text(self) -> str:
        boot = ", boot-up seen" if self.booted else ""
        return (f"boot {self.action}: node 0x{self.node_id:02X} program {_name(self.before)} "
                f"-> {_name(self.status)}{boot}; software id 0x{self.software_id:08X}, flash "
                f"status 0x{self.flash_status:08X}")


def _name(status: ProgramStatus | int) -> str:
    return status.name.lower() if isinstance(status, ProgramStatus) else str(status)


def _status(value: int) -> ProgramStatus | int:
    try:
        return ProgramStatus(value)
    except ValueError:
        return value


def program_control(connection: Connection, action: str, *, timeout: float) -> ProgramReport:
    """Run ``action`` (start, stop, reset) on the connection's node; the connection is opened
    and closed here. Raises :class:`~sva.master.errors.SdoError` (an abort: the node's state
    forbids it) or :class:`~sva.master.errors.Timeout` (no boot-up within ``timeout``)."""
    command = ACTIONS[action]
    watch = HeartbeatWatch(connection.node_id, on_boot=lambda: None)
    node = connection.open(watch.attach)
    try:
        sdo = SdoAccess(connection)
        before = _status(int(sdo.get(Cia301.PROGRAM_CONTROL)))
        with watch.cond:
            last_state = watch.state
        if last_state != NmtState.PRE_OPERATIONAL:
            node.nmt.send_command(NmtCommand.ENTER_PRE_OPERATIONAL)  # handled before the write
        booted = False
        wants_boot = command == ProgramCommand.RESET or (
            command == ProgramCommand.START and before != ProgramStatus.STARTED)
        with watch.cond:
            mark = watch.seq  # taken before the write: a boot-up that follows at once counts
        sdo.set(Cia301.PROGRAM_CONTROL, int(command))
        if wants_boot:
            if not watch.wait_state(mark, NmtState.INITIALISING, timeout):
                raise Timeout(f"no boot-up from node 0x{connection.node_id:02X} within "
                              f"{timeout:g} s "
                              f"after the {action}")
            booted = True
        return ProgramReport(
            connection.node_id, action, before, _status(int(sdo.get(Cia301.PROGRAM_CONTROL))),
            int(sdo.get(Cia301.PROGRAM_SOFTWARE_ID)), int(sdo.get(Cia301.PROGRAM_FLASH_STATUS)),
            booted)
    finally:
        connection.close()
