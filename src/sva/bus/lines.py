"""Two CAN lines as one python-can bus, and a line that can be made to fail (for tests).

:class:`TwoLineBus` is the plumbing both ends of a two-line (CiA 302-6 bus-line redundancy)
network share: it owns two buses (line A, the default, and line B, the redundant one), reads
both on a thread each into one queue, tags every received frame with its line
(``msg.channel`` is ``"A"`` or ``"B"``) and sends on whichever line its subclass picks. The
rules (which frame on which line, when to switch) are the subclass's: the node's are in
:mod:`sva.node.lines`, the master's failover in :mod:`sva.master.connection`.

:class:`FaultyBus` wraps one line's bus and fails it on demand, the way a real line fails:

* ``drop``: a dead line (cut cable, dead transceiver): nothing arrives; with
  ``send_fails`` sends raise too (no acknowledge: the controller reports Tx errors), else they
  vanish silently;
* ``corrupt``: every frame is destroyed on the wire: receivers see CAN error frames (CRC
  error), sends raise (the sender sees the error frame);
* ``jam``: a babbling node floods the line with high-priority frames (CAN-ID 0x001, which
  wins every arbitration): receivers see only the flood, sends raise (arbitration lost until
  the transmit timeout).

The hub's :meth:`sva.bus.hub.Hub.fail_line` applies the same modes to a whole hub (one hub is
one line).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections.abc import Sequence
from enum import Enum
from typing import Any

import can

logger = logging.getLogger(__name__)

__all__ = ["BABBLE_ID", "LINE_NAMES", "FaultyBus", "LineFaultMode", "TwoLineBus"]

#: What a ``jam`` floods the line with: the highest-priority CAN-ID no CANopen service uses.
BABBLE_ID = 0x001
#: ``msg.channel`` of a frame received on line A / line B.
LINE_NAMES = ("A", "B")
#: CAN error-frame class bit for "bus off" (linux/can/error.h CAN_ERR_BUSOFF).
CAN_ERR_BUSOFF = 0x040
#: Frames the readers may queue before dropping (a flood must not eat the memory).
RX_QUEUE_SIZE = 10_000
#: Receive timeout of the reader threads (bounds how long a shutdown takes).
READ_PERIOD = 0.05


class LineFaultMode(str, Enum):
    """How a line fails (see the module docstring)."""

    NONE = "none"
    DROP = "drop"
    CORRUPT = "corrupt"
    JAM = "jam"


def fault_mode(mode: str | LineFaultMode) -> LineFaultMode:
    """Parse a mode name; :class:`ValueError` names the valid ones."""
    try:
        return LineFaultMode(mode)
    except ValueError:
        valid = ", ".join(m.value for m in LineFaultMode)
        raise ValueError(f"line fault mode must be one of {valid}, not {mode!r}") from None


def babble_frame() -> can.Message:
    return can.Message(arbitration_id=BABBLE_ID, is_extended_id=False, data=b"\xff" * 8)


def error_frame(of: can.Message | None = None) -> can.Message:
    """A CAN error frame (CRC error) where ``of`` was destroyed on the wire."""
    return can.Message(is_error_frame=True, arbitration_id=0x004, is_extended_id=False,
                       dlc=8, data=bytes(8), timestamp=of.timestamp if of is not None else 0.0)


class FaultyBus(can.BusABC):
    """A python-can bus that passes through to ``inner`` until :meth:`fail` is called.

    :param inner: the real bus; shut down with this one.
    :param send_fails: in ``drop`` mode, whether sends raise (the controller sees no
        acknowledge) or vanish.
    """

    def __init__(self, inner: can.BusABC, *, send_fails: bool = False, **kwargs: Any) -> None:
        self.inner = inner
        self.send_fails = send_fails
        self.channel_info = f"faulty {inner.channel_info}"
        self._mode = LineFaultMode.NONE
        self.dropped = 0  # frames the fault ate (received or sent)
        super().__init__(channel=getattr(inner, "channel", None) or "faulty", **kwargs)

    @property
    def mode(self) -> LineFaultMode:
        return self._mode

    def fail(self, mode: str | LineFaultMode) -> None:
        """Fail the line from now on (``none`` restores it)."""
        self._mode = fault_mode(mode)
        logger.info("line %s: fault %s", self.inner.channel_info, self._mode.value)

    def restore(self) -> None:
        self.fail(LineFaultMode.NONE)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._mode == LineFaultMode.JAM:
            # The real frames are lost under the flood; the wait bounds the flood to about
            # 500 frames/s (a 50 kbit/s line carries some 400) instead of a busy loop.
            self.inner.recv(0.002)
            return babble_frame(), False
        msg = self.inner.recv(timeout)
        mode = self._mode  # as it is now that the frame is in (the wait may have been long)
        if msg is None or mode == LineFaultMode.NONE:
            return msg, False
        self.dropped += 1
        if mode == LineFaultMode.CORRUPT:
            return error_frame(msg), False
        return None, False  # DROP

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        mode = self._mode
        if mode == LineFaultMode.NONE:
            self.inner.send(msg, timeout)
            return
        self.dropped += 1
        if mode == LineFaultMode.DROP and not self.send_fails:
            return
        raise can.CanOperationError(f"line {self.inner.channel_info}: send failed ({mode.value})")

    def shutdown(self) -> None:
        with contextlib.suppress(Exception):
            self.inner.shutdown()
        super().shutdown()


class TwoLineBus(can.BusABC):
    """Two buses (line A, line B) read into one queue; frames tagged with their line.

    Subclasses decide in :meth:`_accept` whether a received frame is handed out and in
    :meth:`send` on which line(s) a frame goes (with :meth:`send_on`). The lines are owned:
    :meth:`shutdown` shuts both down.
    """

    def __init__(self, lines: Sequence[can.BusABC], **kwargs: Any) -> None:
        if len(lines) != 2:
            raise ValueError(f"two lines (A and B) are needed, not {len(lines)}")
        self.lines: tuple[can.BusABC, can.BusABC] = (lines[0], lines[1])
        self.channel_info = " + ".join(
            f"{name}: {bus.channel_info}" for name, bus in zip(LINE_NAMES, self.lines, strict=True))
        self._rx: queue.Queue[can.Message] = queue.Queue(RX_QUEUE_SIZE)
        self._closed = threading.Event()
        self.rx_dropped = 0
        self.read_errors = [0, 0]
        super().__init__(channel="two-line", **kwargs)
        self._readers = [
            threading.Thread(target=self._read, args=(i,), name=f"sva-line-{LINE_NAMES[i]}",
                             daemon=True) for i in (0, 1)]
        for reader in self._readers:
            reader.start()

    def _accept(self, line: int, msg: can.Message) -> bool:
        """Whether a frame received on ``line`` is handed out (called on the reader thread)."""
        return True

    def _read_error(self, line: int, exc: Exception) -> None:
        """A receive on ``line`` raised (called on the reader thread)."""

    def _read(self, line: int) -> None:
        bus = self.lines[line]
        while not self._closed.is_set():
            try:
                msg = bus.recv(READ_PERIOD)
            except Exception as exc:  # a dead line raises on every receive: count, back off
                self.read_errors[line] += 1
                self._read_error(line, exc)
                self._closed.wait(0.05)  # throttle (not synchronisation)
                continue
            if msg is None:
                continue
            msg.channel = LINE_NAMES[line]
            if not self._accept(line, msg):
                continue
            try:
                self._rx.put_nowait(msg)
            except queue.Full:
                self.rx_dropped += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._closed.is_set():
            raise can.CanOperationError("two-line bus is shut down")
        try:
            return self._rx.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def send_on(self, line: int, msg: can.Message, timeout: float | None = None) -> None:
        """Send on one line (raises what that line's bus raises)."""
        self.lines[line].send(msg, timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_on(0, msg, timeout)

    def shutdown(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        for reader in self._readers:
            if reader is not threading.current_thread():
                reader.join(2.0)
        for bus in self.lines:
            with contextlib.suppress(Exception):
                bus.shutdown()
        super().shutdown()
