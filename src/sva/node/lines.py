"""Bus-line redundancy of the node: two CAN lines, after CiA 302-6 as far as it is public.

The rules follow the reference note (siis-services.md section 5: CiA 302-6 as socketcanopen
codes it, [BG]); docs/line-redundancy.md says what was assumed where the public sources stop.

* :class:`LineSelector` is the decision logic, without threads or CAN: the active line, the
  heartbeat evaluation windows, the channel error counter (0x1F60 sub 4/5), "indicate active
  interface" (0x07F), the 0x6012 counters. It is driven with an explicit ``now``.
* :class:`NodeLines` is the node's bus: a :class:`~sva.bus.lines.TwoLineBus` that routes by
  CAN-ID. Boot-up and heartbeat go out on both lines, an SDO (or LSS) answer on the line its
  request came in on, everything else (PDOs, EMCY) on the active line. NMT commands, SDO and
  LSS requests and heartbeats are taken from both lines (one NMT state for the node: see the
  docs); SYNC, TIME, PDOs and other nodes' EMCYs from the active line only.
* :class:`LineObjects` ties a :class:`NodeLines` to a device: 0x1F60 configures it, 0x6012
  and 0x1F60 sub 5 show its counters, and a line fault is reported by EMCY 0x8100 on the
  line the node switched to.

Lock order: the device lock may be held when :meth:`NodeLines.send` takes the selector lock;
the selector lock is never held while a listener (which calls into the device) runs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from sva.bus.lines import CAN_ERR_BUSOFF, TwoLineBus
from sva.profile import Cia301, EmcyCode, ErrorRegister, Line, LineFault, Sva, cob

if TYPE_CHECKING:  # the device imports this module
    from sva.node.device import CanopenDevice

logger = logging.getLogger(__name__)

__all__ = ["LineConfig", "LineCounters", "LineEvent", "LineObjects", "LineSelector", "NodeLines"]

#: Heartbeats of one node in a window that make a line "good" for it ([BG]: >= 3).
STRONG_COUNT = 3
#: Channel error counter step per failed send ([BG]); a good send takes 1 off.
TX_ERROR_STEP = 4
_HEARTBEATS = range(cob.HEARTBEAT_BASE + 1, cob.HEARTBEAT_BASE + 0x80)
_SDO_REQUESTS = range(cob.SDO_RX_BASE + 1, cob.SDO_RX_BASE + 0x80)
_SDO_ANSWERS = range(cob.SDO_TX_BASE + 1, cob.SDO_TX_BASE + 0x80)
#: CAN-IDs below EMCY/SYNC that no CANopen service uses (a babbling node's favourites).
_UNUSED_HIGH_PRIORITY = range(cob.NMT + 1, cob.INDICATE_ACTIVE_INTERFACE)


@dataclass(frozen=True)
class LineConfig:
    """0x1F60, in seconds (the object holds milliseconds; see docs/line-redundancy.md)."""

    max_tx_delay: float = 0.020  # sub 1: a send not done by then is a Tx error
    evaluation_power_on: float = 2.0  # sub 2
    evaluation_reset: float = 1.0  # sub 3: after reset communication, and in operation
    threshold: int = 16  # sub 4: channel error counter threshold


@dataclass
class LineCounters:
    """One line's counters (0x6012) and its [BG] channel error counter."""

    tx_errors: int = 0
    rx_errors: int = 0
    bus_off: int = 0
    channel_errors: int = 0


@dataclass(frozen=True)
class LineEvent:
    """A switch of the active line (``kind == "switch"``) or a failed line seen good again
    (``"recovered"``, ``old`` is that line). ``reason`` is None for a switch that is not a
    fault (indicated by the master, evaluation back to the default line)."""

    kind: str
    old: Line
    new: Line
    reason: LineFault | None = None
    announce: bool = False


@dataclass
class _Window:
    kind: str  # "power-on", "reset" or "supervise"
    end: float
    counts: tuple[dict[int, int], dict[int, int]] = field(default_factory=lambda: ({}, {}))

    def strong(self, line: Line) -> set[int]:
        return {n for n, c in self.counts[line].items() if c >= STRONG_COUNT}

    def seen(self, line: Line) -> set[int]:
        return set(self.counts[line])


class LineSelector:
    """Which line is active, and when to switch (no threads, no CAN: explicit ``now``)."""

    def __init__(self, config: LineConfig | None = None) -> None:
        self.config = config or LineConfig()
        self.active = Line.A
        self.lines = (LineCounters(), LineCounters())
        self.switches = 0
        self.faulty: set[Line] = set()  # lines left for a fault, not seen good since
        self._window: _Window | None = None
        self._booted = False

    @property
    def window(self) -> str | None:
        return self._window.kind if self._window is not None else None

    def window_counts(self, line: Line) -> dict[int, int]:
        """Heartbeats per node counted on ``line`` in the current window (a copy)."""
        return dict(self._window.counts[line]) if self._window is not None else {}

    def heartbeat_lines(self) -> tuple[Line, ...]:
        """The lines the heartbeat goes on: both, except one whose channel error counter
        reached the threshold ([BG]: heartbeat stopped there), never none."""
        good = tuple(line for line in Line if not self._tx_failed(line))
        return good or (self.active,)

    def on_boot(self, now: float) -> None:
        """The node sent its boot-up: the power-on (first) or reset-communication window.
        (A reset keeps the active line; its window may bring the node back to line A.)"""
        kind = "reset" if self._booted else "power-on"
        self._booted = True
        for counters in self.lines:
            counters.channel_errors = 0
        length = (self.config.evaluation_reset if kind == "reset"
                  else self.config.evaluation_power_on)
        self._window = _Window(kind, now + length)

    def on_heartbeat(self, line: Line, node_id: int, now: float) -> None:
        if self._window is not None:
            counts = self._window.counts[line]
            counts[node_id] = counts.get(node_id, 0) + 1

    def on_indicate(self, line: Line) -> list[LineEvent]:
        """0x07F arrived on ``line``: the master makes it the active line (not announced)."""
        self.lines[line].channel_errors = 0
        events = self._recovered(line)
        if line != self.active:
            events.append(self._switch(line, None, announce=False))
        return events

    def on_tx(self, line: Line, ok: bool) -> list[LineEvent]:
        counters = self.lines[line]
        if ok:
            counters.channel_errors = max(0, counters.channel_errors - 1)
            return []
        counters.tx_errors += 1
        counters.channel_errors = min(self.config.threshold,
                                      counters.channel_errors + TX_ERROR_STEP)
        if line == self.active and self._tx_failed(line) and not self._tx_failed(line.other):
            return [self._switch(line.other, LineFault.TX_ERRORS)]
        return []

    def on_rx_error(self, line: Line, *, bus_off: bool = False) -> None:
        self.lines[line].rx_errors += 1
        if bus_off:
            self.lines[line].bus_off += 1

    def process(self, now: float) -> list[LineEvent]:
        """End the evaluation window when it is due; the next one supervises."""
        window = self._window
        if window is None or now < window.end:
            return []
        events = [e for line in sorted(self.faulty) if line != self.active
                  and window.strong(line) and not self._tx_failed(line)
                  for e in self._recovered(line)]
        events += self._evaluate(window)
        self._window = _Window("supervise", now + self.config.evaluation_reset)
        return events

    def _evaluate(self, window: _Window) -> list[LineEvent]:
        active, other = self.active, self.active.other
        if window.kind == "supervise":
            # A node heard on the other line all window long but not once on this one: this
            # line no longer reaches it. (No automatic way back: the master decides, 0x07F.)
            lost = window.strong(other) - window.seen(active)
            if lost and not self._tx_failed(other):
                logger.warning("line %s: nodes %s heard on line %s only: switching",
                               active.name, sorted(lost), other.name)
                return [self._switch(other, LineFault.SILENT)]
            return []
        if active == Line.A:
            # [BG]: no node >= 3 on the default line -> redundant; here only if some node is
            # >= 3 on the redundant line (a node alone on both lines stays on its default).
            if window.strong(Line.B) and not window.strong(Line.A):
                return [self._switch(Line.B, LineFault.EVALUATION)]
            return []
        if window.kind == "reset" and window.strong(Line.A) and not self._tx_failed(Line.A):
            return [*self._recovered(Line.A), self._switch(Line.A, None)]
        return []

    def _tx_failed(self, line: Line) -> bool:
        return self.lines[line].channel_errors >= self.config.threshold

    def _switch(self, new: Line, reason: LineFault | None, *, announce: bool = True) -> LineEvent:
        old, self.active = self.active, new
        self.switches += 1
        if reason is not None:
            self.faulty.add(old)
        self.faulty.discard(new)
        logger.warning("active CAN line %s -> %s (%s)", old.name, new.name,
                       reason.name if reason is not None else "no fault")
        return LineEvent("switch", old, new, reason, announce)

    def _recovered(self, line: Line) -> list[LineEvent]:
        if line not in self.faulty:
            return []
        self.faulty.discard(line)
        logger.info("CAN line %s good again", line.name)
        return [LineEvent("recovered", line, self.active)]


#: Called with each :class:`LineEvent`, outside the selector lock.
LineListener = Callable[[LineEvent], None]


class NodeLines(TwoLineBus):
    """The node's bus on two lines (A default, B redundant), routing as the module says.

    :param lines: the buses of line A and line B, owned (shut down with this one).
    :param clock: monotonic seconds, for the evaluation windows.
    """

    def __init__(self, lines: Sequence[can.BusABC], *, config: LineConfig | None = None,
                 clock: Callable[[], float] = time.monotonic, **kwargs: Any) -> None:
        self._lock = threading.Lock()
        self.selector = LineSelector(config)
        self._clock = clock
        self._reply_line: dict[int, Line] = {}
        self._deferred: list[LineEvent] = []  # events of sends, handled by the next tick
        self._listeners: list[LineListener] = []
        #: Called before the boot-up goes out, to re-read 0x1F60 (a reset reloads it).
        self.config_source: Callable[[], LineConfig] | None = None
        #: Called after every :meth:`tick` (outside the lock).
        self.on_tick: Callable[[], None] | None = None
        super().__init__(lines, **kwargs)

    @property
    def active(self) -> Line:
        return self.selector.active

    def add_listener(self, listener: LineListener) -> None:
        self._listeners.append(listener)

    def configure(self, config: LineConfig) -> None:
        with self._lock:
            self.selector.config = config

    def window_counts(self, line: Line) -> dict[int, int]:
        with self._lock:
            return self.selector.window_counts(line)

    def counters(self) -> tuple[Line, LineCounters, LineCounters, int]:
        """(active line, line A, line B, switches), copies."""
        with self._lock:
            a, b = (LineCounters(**vars(c)) for c in self.selector.lines)
            return self.selector.active, a, b, self.selector.switches

    # -- receiving (reader threads) ---------------------------------------------------------
    def _accept(self, line: int, msg: can.Message) -> bool:
        which = Line(line)
        events: list[LineEvent] = []
        can_id = msg.arbitration_id
        with self._lock:
            sel = self.selector
            if msg.is_error_frame:
                sel.on_rx_error(which, bus_off=bool(can_id & CAN_ERR_BUSOFF))
                return False
            if msg.is_extended_id or msg.is_remote_frame:
                return which == sel.active
            if can_id == cob.INDICATE_ACTIVE_INTERFACE:
                events = sel.on_indicate(which)
                deliver = False
            elif can_id in _UNUSED_HIGH_PRIORITY:  # babble: counted, never served
                sel.on_rx_error(which)
                deliver = False
            elif can_id in _HEARTBEATS:
                sel.on_heartbeat(which, can_id - cob.HEARTBEAT_BASE, self._clock())
                deliver = True
            elif can_id in _SDO_REQUESTS or can_id == cob.LSS_MASTER:
                self._reply_line[can_id] = which
                deliver = True
            else:
                deliver = can_id == cob.NMT or which == sel.active
        self._handle(events)
        return deliver

    def _read_error(self, line: int, exc: Exception) -> None:
        with self._lock:
            self.selector.on_rx_error(Line(line))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # The device's Notifier polls here every few tens of ms: it drives the windows too.
        self.tick()
        return super()._recv_internal(timeout)

    def tick(self, now: float | None = None) -> None:
        """End a due evaluation window; then :attr:`on_tick` (the counters' publisher)."""
        with self._lock:
            events = [*self._deferred, *self.selector.process(self._clock() if now is None
                                                                else now)]
            self._deferred.clear()
        self._handle(events)
        if self.on_tick is not None:
            try:
                self.on_tick()
            except Exception:
                logger.exception("line tick hook failed")

    # -- sending -----------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        can_id = msg.arbitration_id
        events: list[LineEvent] = []
        if can_id in _HEARTBEATS and bytes(msg.data[:1]) == b"\x00":  # boot-up
            config = self.config_source() if self.config_source is not None else None
            with self._lock:
                if config is not None:
                    self.selector.config = config
                self.selector.on_boot(self._clock())
        with self._lock:
            targets = self._targets(can_id)
            delay = self.selector.config.max_tx_delay
        sent, error = False, None
        for line in targets:
            try:
                self.send_on(line, msg, delay)
            except can.CanError as exc:
                error, ok = exc, False
            else:
                sent = ok = True
            with self._lock:
                events += self.selector.on_tx(line, ok)
        if events:
            # Not here: the sender may hold a lock of its own around this send (canopen's
            # Network.send_lock), which the EMCY of the event would need. The next tick.
            with self._lock:
                self._deferred += events
        if not sent:
            raise can.CanOperationError(
                f"0x{can_id:03X} not sent on line {'/'.join(t.name for t in targets)}: {error}")

    def _targets(self, can_id: int) -> tuple[Line, ...]:
        sel = self.selector
        if can_id in _HEARTBEATS:
            return sel.heartbeat_lines()
        if can_id in _SDO_ANSWERS:
            request = can_id - cob.SDO_TX_BASE + cob.SDO_RX_BASE
            return (self._reply_line.get(request, sel.active),)
        if can_id == cob.LSS_SLAVE:
            return (self._reply_line.get(cob.LSS_MASTER, sel.active),)
        return (sel.active,)

    # -- events ------------------------------------------------------------------------------
    def _handle(self, events: list[LineEvent]) -> None:
        for event in events:
            if event.kind == "switch" and event.announce:
                try:
                    self.send_on(event.new, can.Message(
                        arbitration_id=cob.INDICATE_ACTIVE_INTERFACE, is_extended_id=False))
                except can.CanError as exc:
                    logger.warning("cannot announce line %s: %s", event.new.name, exc)
            for listener in list(self._listeners):
                try:
                    listener(event)
                except Exception:
                    logger.exception("line listener failed on %s", event)


class LineObjects:
    """The device side: 0x1F60 configures the lines, 0x6012 shows them, EMCY reports faults."""

    def __init__(self, device: CanopenDevice, lines: NodeLines) -> None:
        self._device = device
        self._lines = lines
        self._published: tuple[int, ...] | None = None
        lines.config_source = self.config
        lines.on_tick = self.publish
        lines.add_listener(self._on_event)
        device.add_write_listener(self._on_write)
        lines.configure(self.config())

    def config(self) -> LineConfig:
        def get(obj: Any) -> int:
            return int(self._device.get_value(obj.index, obj.subindex))

        return LineConfig(max_tx_delay=get(Cia301.MAX_TX_DELAY_MS) / 1000.0,
                          evaluation_power_on=get(Cia301.EVALUATION_POWER_ON_MS) / 1000.0,
                          evaluation_reset=get(Cia301.EVALUATION_RESET_MS) / 1000.0,
                          threshold=get(Cia301.CHANNEL_ERROR_THRESHOLD))

    def publish(self) -> None:
        """Write the counters into 0x6012 and 0x1F60 sub 5 (only when they changed)."""
        active, a, b, switches = self._lines.counters()
        values = (a.tx_errors, a.rx_errors, a.bus_off, b.tx_errors, b.rx_errors, b.bus_off,
                  int(active), switches, a.channel_errors)
        if values == self._published:
            return
        self._published = values
        objs = (Sva.LINE_A_TX_ERRORS, Sva.LINE_A_RX_ERRORS, Sva.LINE_A_BUS_OFF,
                Sva.LINE_B_TX_ERRORS, Sva.LINE_B_RX_ERRORS, Sva.LINE_B_BUS_OFF,
                Sva.ACTIVE_LINE, Sva.LINE_SWITCHES, Cia301.CHANNEL_ERROR_COUNTER)
        limits = (0xFFFFFFFF,) * 6 + (1, 0xFFFF, 0xFF)
        for obj, value, high in zip(objs, values, limits, strict=True):
            self._device.set_value(obj.index, obj.subindex, min(value, high))

    def _on_write(self, index: int, subindex: int, value: object) -> None:
        if index == Cia301.REDUNDANCY:
            self._lines.configure(self.config())

    def _on_event(self, event: LineEvent) -> None:
        device = self._device
        if event.kind == "switch" and event.reason is not None:
            # A new fault: one EMCY naming it, sent on the line the node is now active on.
            device.clear_error(EmcyCode.COMMUNICATION)
            device.raise_error(EmcyCode.COMMUNICATION, ErrorRegister.COMMUNICATION,
                               bytes([int(event.reason), int(event.old), int(event.new)]))
        elif not self._lines.selector.faulty:
            device.clear_error(EmcyCode.COMMUNICATION)
        self.publish()
