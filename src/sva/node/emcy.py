"""EMCY producer (CiA 301) with the error register 0x1001 and error history 0x1003.

* An error becomes active with :meth:`EmcyProducer.raise_error`: 0x1001 gets its register
  bits plus bit 0 (generic, set whenever any error is active), 0x1003 gets a new entry at
  sub 1 (older entries move up, at most 8 are kept; bits 0-15 error code, bits 16-31 the
  first two manufacturer bytes) and an EMCY frame is sent.
* :meth:`EmcyProducer.clear_error` removes it; when the last active error clears, the
  "error reset" frame (code 0x0000) is sent.
* Frames go to the COB-ID in 0x1014 (bit 31 set = EMCY disabled: the register and history
  are still maintained) and respect the inhibit time 0x1015 (100 us units): frames that come
  too early are queued and sent by :meth:`process`.
* A write of 0x1014 (read-only in this EDS, checked anyway should an EDS make it writable) is
  refused with 0x06090030 if it sets bit 29 / bit 30 or a 29-bit CAN-ID, changes the CAN-ID
  while EMCY is valid (CiA 301: only while bit 31 = 1), or makes EMCY valid on a CAN-ID
  CiA 301 restricts (:func:`sva.node.pdo.is_restricted_can_id`; the default 0x80 + node-ID
  is not restricted).
* A frame withheld by the NMT state (STOPPED) is not lost: as soon as EMCY is allowed again
  (the first :meth:`process` out of STOPPED), the errors raised meanwhile that are still active
  are sent, then the "error reset" if one was withheld and no error is left, so that the
  master's view ends where the device is. (A frame dropped because 0x1014 disables EMCY is
  not replayed: that is the configuration, not a state.)
* Writing 0 to 0x1003 sub 0 clears the history; any other value is refused (0x06090030).
  Reading an entry above the number of errors gives 0x08000024.
"""

from __future__ import annotations

import logging
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from sva.node.errors import AbortCode, SdoAbort
from sva.node.objects import ObjectStore, Origin
from sva.node.od import Entry, Value
from sva.node.pdo import is_restricted_can_id
from sva.profile import Cia301, EmcyCode, ErrorRegister
from sva.profile.cob import (
    CAN_ID_MASK,
    COB_ID_EXTENDED,
    COB_ID_INVALID,
    COB_ID_NO_RTR,
    EXTENDED_ID_BITS,
)

# ErrorRegister is re-exported for sva.node.app, which is being rewritten elsewhere.
__all__ = ["ActiveError", "EmcyProducer", "ErrorRegister"]

logger = logging.getLogger(__name__)

#: Most frames kept waiting for the inhibit time; older ones are dropped beyond this.
QUEUE_LENGTH = 16
#: Slack on time comparisons (float sums of periods are not exact).
TIME_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ActiveError:
    code: int
    register: int
    manufacturer: bytes


Send = Callable[[int, bytes], None]


class EmcyProducer:
    def __init__(self, store: ObjectStore, send: Send, can_send: Callable[[], bool]) -> None:
        self._store = store
        self._send = send
        self._can_send = can_send
        self._active: dict[int, ActiveError] = {}
        self._history: list[int] = []
        self._queue: deque[bytes] = deque()
        self._last_tx: float | None = None
        self.cob_id = 0
        self.enabled = False
        self._inhibit = 0.0
        history = store.dictionary.od[Cia301.ERROR_HISTORY]
        self.history_length = max(sub for sub in getattr(history, "subindices", {0: None}))
        #: Frames dropped because the inhibit queue was full.
        self.overflows = 0
        #: Frames not sent (STOPPED or EMCY disabled).
        self.suppressed = 0
        #: Codes whose frame the NMT state withheld (ERROR_RESET included), oldest first.
        self._withheld: list[int] = []
        store.add_check((Cia301.ERROR_HISTORY,), self._check_history_write)
        store.add_check((Cia301.EMCY_COB_ID.index,), self._check_cob_id_write)
        store.set_action(Cia301.ERROR_HISTORY, self._history_write)
        store.set_read_hook(Cia301.ERROR_HISTORY, self._history_read)
        self.configure()

    # -- configuration -------------------------------------------------------------------
    def configure(self) -> None:
        """Re-read 0x1014 and 0x1015."""
        cob = int(self._store.value(Cia301.EMCY_COB_ID.index))
        self.enabled = not cob & COB_ID_INVALID
        self.cob_id = cob & CAN_ID_MASK
        self._inhibit = int(self._store.value(Cia301.EMCY_INHIBIT.index)) * 100e-6

    def reset_communication(self) -> None:
        """After 0x1000-0x1FFF were reloaded: history empty, register from the active errors."""
        self._history = []
        self._queue.clear()
        self._withheld = []
        self._last_tx = None
        self.configure()
        self._write_history()
        self._update_register()

    @property
    def active_errors(self) -> dict[int, ActiveError]:
        return dict(self._active)

    @property
    def history(self) -> list[int]:
        return list(self._history)

    @property
    def error_register(self) -> int:
        register = 0
        for error in self._active.values():
            register |= error.register
        if self._active:
            register |= ErrorRegister.GENERIC
        return register & 0xFF

    # -- API -----------------------------------------------------------------------------
    def raise_error(
        self,
        code: int,
        register: int = ErrorRegister.GENERIC,
        manufacturer: bytes = b"",
        *,
        now: float,
    ) -> bool:
        """Make ``code`` active; return False if it already was (no new frame then)."""
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"EMCY code must be 0x0001..0xFFFF, not 0x{code:X}")
        if code in self._active:
            return False
        manufacturer = bytes(manufacturer[:5]).ljust(5, b"\x00")
        self._active[code] = ActiveError(code, int(register) & 0xFF, manufacturer)
        info = int.from_bytes(manufacturer[:2], "little")
        self._history.insert(0, (info << 16) | code)
        del self._history[self.history_length :]
        self._write_history()
        self._update_register()
        logger.warning("EMCY 0x%04X raised (register 0x%02X)", code, self.error_register)
        self._emit(code, manufacturer, now)
        return True

    def clear_error(self, code: int, *, now: float) -> bool:
        """Clear ``code``; send the reset frame when no error is left. False if not active."""
        if self._active.pop(code, None) is None:
            return False
        self._update_register()
        logger.info("EMCY 0x%04X cleared", code)
        if not self._active:
            self._emit(EmcyCode.ERROR_RESET, bytes(5), now)
        return True

    def forget(self, predicate: Callable[[int], bool]) -> None:
        """Drop active errors silently (their cause was reset)."""
        for code in [c for c in self._active if predicate(c)]:
            del self._active[code]
        self._update_register()

    def process(self, now: float) -> None:
        if not self._withheld and not self._queue:
            return  # nothing waits (the usual case, every few ms): no state to ask for
        if not self._can_send():
            return  # queued frames wait for a state that allows EMCY, as new ones do
        if self._withheld:
            self._resume(now)
        while self._queue and self._inhibit_elapsed(now):
            self._transmit(self._queue.popleft(), now)

    def _resume(self, now: float) -> None:
        """EMCY is allowed again: send what the NMT state withheld and still holds."""
        withheld, self._withheld = self._withheld, []
        for code in withheld:
            error = self._active.get(code)
            if error is not None:
                self._emit(code, error.manufacturer, now)
        if EmcyCode.ERROR_RESET in withheld and not self._active:
            self._emit(EmcyCode.ERROR_RESET, bytes(5), now)

    # -- internals -----------------------------------------------------------------------
    def _emit(self, code: int, manufacturer: bytes, now: float) -> None:
        frame = struct.pack("<HB5s", code, self.error_register, manufacturer)
        if not self.enabled or not self._can_send():
            self.suppressed += 1
            if self.enabled and code not in self._withheld:
                self._withheld.append(code)
            return
        if not self._queue and self._inhibit_elapsed(now):
            self._transmit(frame, now)
            return
        if len(self._queue) >= QUEUE_LENGTH:
            self._queue.popleft()
            self.overflows += 1
        self._queue.append(frame)

    def _inhibit_elapsed(self, now: float) -> bool:
        return self._last_tx is None or now - self._last_tx >= self._inhibit - TIME_TOLERANCE

    def _transmit(self, frame: bytes, now: float) -> None:
        self._last_tx = now
        self._send(self.cob_id, frame)

    def _update_register(self) -> None:
        register = Cia301.ERROR_REGISTER
        self._store.set(register.index, register.subindex, self.error_register, Origin.DEVICE)

    def _write_history(self) -> None:
        for sub in range(1, self.history_length + 1):
            value = self._history[sub - 1] if sub <= len(self._history) else 0
            self._store.set(Cia301.ERROR_HISTORY, sub, value, Origin.DEVICE)
        self._store.set(Cia301.ERROR_HISTORY, 0, len(self._history), Origin.DEVICE)

    def _check_history_write(self, entry: Entry, value: Value) -> int | None:
        if entry.subindex == 0 and value != 0:
            return AbortCode.INVALID_VALUE
        return None

    def _check_cob_id_write(self, entry: Entry, value: Value) -> int | None:
        new = int(value)
        if new & (COB_ID_EXTENDED | COB_ID_NO_RTR | EXTENDED_ID_BITS):
            return AbortCode.INVALID_VALUE
        old = int(self._store.value(Cia301.EMCY_COB_ID.index))
        old_valid, new_valid = not old & COB_ID_INVALID, not new & COB_ID_INVALID
        if old_valid and new_valid and new & CAN_ID_MASK != old & CAN_ID_MASK:
            return AbortCode.INVALID_VALUE
        if new_valid and is_restricted_can_id(new & CAN_ID_MASK):
            return AbortCode.INVALID_VALUE
        return None

    def _history_write(self, entry: Entry, value: Value) -> None:
        self._history = []
        self._write_history()
        logger.info("Error history cleared")

    def _history_read(self, entry: Entry) -> bytes | None:
        if entry.subindex > len(self._history):
            raise SdoAbort(
                AbortCode.NO_DATA, f"0x{Cia301.ERROR_HISTORY:04X} holds {len(self._history)} errors"
            )
        return None
