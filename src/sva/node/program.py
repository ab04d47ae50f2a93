"""Program control (CiA 302-3 0x1F51, 0x1F56, 0x1F57) and the SIIS bootloader mode.

A CiA 443 (SIIS Level 2) device powers up in *bootloader mode*: the application does not
start by itself and waits for a master's "start" in 0x1F51. This module is that bootloader:

* **bootloader mode** (0x1F51 reads 0 stopped, or 3 no program): NMT, SDO and LSS are served,
  the node sent its boot-up message when it entered PRE-OPERATIONAL (a CiA 301 NMT slave does;
  no public CiA 443 text says whether a bootloader does: this one does), but **no heartbeat**
  (0x1017 is ignored), no PDO, no heartbeat consumer, and no write to an application object
  (0x2000-0x9FFF: abort 0x08000022, the application is not running). The firmware is not
  stepped; the drive holds (:data:`BOOTLOADER_DRIVE`): the valve stays where it is.
* **0x1F51 sub 1 write** (only in PRE-OPERATIONAL, else 0x08000022; other values than 0-3:
  0x06090030): 0 stop (the application halts, the node stays PRE-OPERATIONAL in bootloader
  mode: heartbeat and PDOs stop, no reset, no boot-up), 1 start (started already: nothing to
  do), 2 reset (restart the running application; refused while stopped), 3 clear (only when
  stopped: the program is erased, 0x1F51 reads 3 and 0x1F57 "no valid program"; start is
  then refused, and only a new power-up of the twin brings the program back: see below).
* **start and reset** are applied :data:`START_DELAY` after the write was confirmed, as a
  reset into the application image (Zephyr's ``canopen_program`` resets into the new image):
  an NMT reset node, so the firmware boots from the I/O readings, the node sends a **fresh
  boot-up** and enters PRE-OPERATIONAL with its heartbeat (0x1017) running.
* **0x1F56 sub 1** software identification: CRC32 of the firmware identification (package
  name and version, and the EDS file); **0x1F57 sub 1** flash status (bit 0 busy, bits 1-7
  error code, :mod:`sva.profile.program`).

0x1F50 (program data) is not offered: the firmware of this twin is the Python package that
runs it, so a downloaded image could not change what runs; accepting one would fake a flash.
"Clear" therefore erases the one program the node has until the twin is powered up anew (a
new process); docs/siis-startup.md says so.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Callable
from os import PathLike
from pathlib import Path

import sva
from sva.firmware.io import DriveCommand
from sva.node.errors import AbortCode
from sva.node.heartbeat import TIME_TOLERANCE
from sva.node.objects import ObjectStore
from sva.node.od import Entry, Value
from sva.profile import Cia301, NmtState
from sva.profile.objects import APPLICATION_RANGE
from sva.profile.program import FlashError, ProgramCommand, ProgramStatus, flash_status

logger = logging.getLogger(__name__)

#: Seconds from the confirmed "start"/"reset" write to the reset into the application: the
#: SDO answer goes out first, then the boot-up (a master's ``wait_for_bootup`` after the
#: write sees it; a real device takes tens of ms to reset into its image).
START_DELAY = 0.1
#: The drive while the application is not running: motor at zero speed, the cylinder ports
#: blocked, the fail-safe solenoid kept energised, so the valve stays where it is (held). A
#: de-energised solenoid would release the spring, an ESD at every power-up and every stop.
BOOTLOADER_DRIVE = DriveCommand(omega_cmd=0.0, blocking_open=False, solenoid_energised=True,
                                preload=False, powered=True)


def software_identification(eds_path: str | PathLike[str]) -> int:
    """0x1F56 sub 1: CRC32 of "sva-twin <version>" and the EDS's bytes."""
    ident = f"sva-twin {sva.__version__}\n".encode()
    return zlib.crc32(Path(eds_path).read_bytes(), zlib.crc32(ident)) & 0xFFFFFFFF


class ProgramControl:
    """0x1F51/0x1F56/0x1F57 on the device's object store, and whether the application runs.

    :param nmt_state: the node's NMT state (writes only in PRE-OPERATIONAL).
    :param clock: the device clock (a confirmed start is due :data:`START_DELAY` after it).
    :param started: True: the application starts at power-up (autostart); False: bootloader.
    :param on_start: reset into the application (the device's reset node), from :meth:`process`.
    :param on_stop: the application stopped (PDOs off), with the device lock held.
    """

    def __init__(self, store: ObjectStore, nmt_state: Callable[[], NmtState],
                 clock: Callable[[], float], software_id: int, *, started: bool,
                 on_start: Callable[[], None], on_stop: Callable[[], None]) -> None:
        self._store = store
        self._nmt_state = nmt_state
        self._software_id = software_id
        self._status = ProgramStatus.STARTED if started else ProgramStatus.STOPPED
        self._on_start = on_start
        self._on_stop = on_stop
        self._clock = clock
        self._due: float | None = None  # when a confirmed start/reset is applied
        control = Cia301.PROGRAM_CONTROL
        store.add_check((control.index,), self._check)
        store.set_action(control.index, self._write)
        store.set_read_hook(control.index, self._read_control)
        store.set_read_hook(Cia301.PROGRAM_IDENTIFICATION, self._read_identification)
        store.set_read_hook(Cia301.FLASH_STATUS, self._read_flash_status)
        application = {e.index for e in store.dictionary.entries_in(APPLICATION_RANGE)}
        store.add_check(sorted(application), self._check_application)

    @property
    def status(self) -> ProgramStatus:
        return self._status

    @property
    def started(self) -> bool:
        """Whether the application runs (False: bootloader mode)."""
        return self._status == ProgramStatus.STARTED

    @property
    def start_pending(self) -> bool:
        return self._due is not None

    @property
    def software_id(self) -> int:
        return self._software_id

    @property
    def flash_status(self) -> int:
        if self._status == ProgramStatus.NO_PROGRAM:
            return flash_status(FlashError.NO_VALID_PROGRAM)
        return flash_status(FlashError.OK)

    def process(self, now: float) -> bool:
        """Apply a confirmed start or reset once its delay has passed; whether the
        application runs."""
        if self._due is not None and now >= self._due - TIME_TOLERANCE:
            self._due = None
            self._status = ProgramStatus.STARTED
            logger.info("Program control: starting the application")
            self._on_start()
        return self.started

    # -- the objects ------------------------------------------------------------------------
    def _check(self, entry: Entry, value: Value) -> int | None:
        if entry.subindex != Cia301.PROGRAM_CONTROL.subindex:
            return None
        try:
            command = ProgramCommand(int(value))
        except ValueError:
            return AbortCode.INVALID_VALUE
        if self._nmt_state() != NmtState.PRE_OPERATIONAL or self._due is not None:
            return AbortCode.DATA_DEVICE_STATE  # also: a start is already under way
        status = self._status
        if command == ProgramCommand.CLEAR and status == ProgramStatus.STARTED:
            return AbortCode.DATA_DEVICE_STATE  # clear only a stopped program
        if command == ProgramCommand.START and status == ProgramStatus.NO_PROGRAM:
            return AbortCode.DATA_DEVICE_STATE  # nothing to start
        if command == ProgramCommand.RESET and status != ProgramStatus.STARTED:
            return AbortCode.DATA_DEVICE_STATE  # no running program to reset
        return None

    def _write(self, entry: Entry, value: Value) -> None:
        command = ProgramCommand(int(value))
        if command == ProgramCommand.STOP:
            if self._status == ProgramStatus.STARTED:
                self._status = ProgramStatus.STOPPED
                logger.info("Program control: application stopped (bootloader mode)")
                self._on_stop()
        elif command == ProgramCommand.CLEAR:
            self._status = ProgramStatus.NO_PROGRAM
            logger.info("Program control: program cleared")
        elif command == ProgramCommand.RESET or self._status != ProgramStatus.STARTED:
            self._due = self._clock() + START_DELAY
            if command == ProgramCommand.RESET:
                self._status = ProgramStatus.STOPPED  # it runs again at the reset

    def _check_application(self, entry: Entry, value: Value) -> int | None:
        if self.started:
            return None
        return AbortCode.DATA_DEVICE_STATE  # bootloader mode: the application is not running

    def _read_control(self, entry: Entry) -> bytes | None:
        if entry.subindex != Cia301.PROGRAM_CONTROL.subindex:
            return None
        return entry.encode(int(self._status))

    def _read_identification(self, entry: Entry) -> bytes | None:
        if entry.subindex != Cia301.PROGRAM_SOFTWARE_ID.subindex:
            return None
        return entry.encode(self._software_id)

    def _read_flash_status(self, entry: Entry) -> bytes | None:
        if entry.subindex != Cia301.PROGRAM_FLASH_STATUS.subindex:
            return None
        return entry.encode(self.flash_status)
