"""``svamaster monitor``: rows of process data that each belong to one sample of the device.

Why rows are aligned. The node writes a whole status into its object dictionary at once
(one *publish*, every 10 ms) and then sends the TPDOs whose data changed, in TPDO-number
order, within the same step of its loop; a TPDO whose inhibit time has not run out waits.
With the EDS's defaults TPDO1 (position, torque) may go every publish, TPDO3 (twin position
and torque) at most every 200 ms. The values of a TPDO with a short inhibit time that was not
sent are therefore still current (change of state: they did not change), while those of the
slow TPDO are not: showing the newest value of every object on each TPDO1 frame put a twin up
to 200 ms old beside a fresh sensor value (58.72 vs 53.53 deg in a stroke).

:class:`SampleAligner` groups the frames into the bursts of one publish (a frame starts a new
group when its TPDO number is not higher than the last one of the group, or when it comes
more than :data:`BURST_GAP` after the group's first frame) and makes one
:class:`AlignedRow` per frame of the *anchor* TPDO: the row TPDO (one carrying position,
torque or the twin values) with the longest inhibit time, TPDO3 by default. The row's
values are those of the anchor's publish:

* the frames of its burst;
* the next frame of a TPDO whose inhibit time kept it out of the burst (its last frame is
  younger than its inhibit time: the node sends it when that runs out, with the same
  publish's values, since the next publish is a period away). The row waits for it until
  then plus :data:`LATE_MARGIN` (``late`` says how long after the anchor it came);
* else the values held from the TPDO's last frame: change of state, they did not change
  (``held`` says which and how old; a TPDO2 at rest is half a second old, and current).

Rows come as often as the anchor (5 a second with the defaults): that is as often as the
device has a twin value to show. The frames carry no sample counter, so the grouping goes by
the frames' time stamps: exact when frames of one publish come within :data:`BURST_GAP`; on a
loaded machine a row may pair values one publish (10 ms) apart, never more (the row's
``held``/``late`` show it). A publish counter in the TPDOs, or synchronous TPDOs on a SYNC
of the master, would make it exact.

The twin's parameter estimates are parameters, read by SDO (9 reads): at the start, when the
state changes, and every :data:`ESTIMATE_REFRESH` s while the valve moves (they only change
in strokes); each row says how old they are.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import shutil
import textwrap
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TextIO

from sva.master.client import SvaMaster
from sva.master.pdo import TpdoFrame, TpdoLayout
from sva.master.records import (
    KEY_POSITION,
    KEY_TORQUE,
    KEY_TWIN_POSITION,
    KEY_TWIN_TORQUE,
    EmcyRecord,
    ObjectKey,
    ProcessData,
    Sample,
    TwinEstimates,
)
from sva.profile import State

logger = logging.getLogger(__name__)

__all__ = ["BURST_GAP", "ESTIMATE_REFRESH", "TWIN_TORQUE_NOTE", "AlignedRow", "EstimateClock",
           "MonitorLimits", "MonitorView", "SampleAligner", "anchor_tpdo", "row_record",
           "run_monitor"]

#: Frames of one publish come back to back (well under a millisecond apart, a few on a
#: loaded machine); the next publish is 10 ms later, and a TPDO its inhibit time held back
#: may come anywhere in between.
BURST_GAP = 0.002
#: How long after its inhibit time runs out a held-back frame may come (see _start_row).
LATE_MARGIN = 0.001
#: Seconds between two SDO reads of the estimates while the valve moves.
ESTIMATE_REFRESH = 1.0
#: The objects a row shows (the anchor is chosen among the TPDOs carrying these).
ROW_KEYS = (KEY_POSITION, KEY_TORQUE, KEY_TWIN_POSITION, KEY_TWIN_TORQUE)
_MOVING = frozenset({State.S3_PRELOADING, State.S7_ESD, State.S9_CLOSING, State.S10_OPENING})
#: Why sensor and twin torque differ at rest. The twin's torque at rest is the pressure its
#: model trapped when the stroke ended (sva.twin.model.DigitalTwin.outputs); the sensor reads
#: what the valve really holds. Before the twin has learned a stroke's efficiency (eta at its
#: start value 0.72 against a plant's 0.88-0.91) it models more pump leakage, which grows
#: with the pressure on the seat, and traps less: measured on a fresh node, -120 against
#: -191 Nm after the first close, 224 against 251 Nm after the first open; -186 against -192
#: and 247 against 249 Nm after the second ones. The torque sensor is checked against the
#: torque of the measured chamber pressures (sva.firmware.trust.Trust.hydraulic_torque),
#: never against the twin, so the gap is no fault.
TWIN_TORQUE_NOTE = (
    "at rest the twin torque is the pressure its model trapped at the end of the stroke, the "
    "sensor the load the valve really holds; until the twin has learned a stroke's "
    "efficiency (the first open and close) it traps less (about 70 Nm less closed, 27 Nm "
    "open), then within a few Nm. No fault: the torque sensor is checked against the "
    "chamber pressures, not the twin")


def anchor_tpdo(layouts: Iterable[TpdoLayout]) -> int | None:
    """The TPDO whose frames make the rows: of those carrying a row object, the one with the
    longest inhibit time (its values go stale between its frames), the highest number on a
    tie (it is sent last in a publish). ``None``: no row object is mapped."""
    best: tuple[int, int] | None = None
    for lay in layouts:
        if not any(key in ROW_KEYS for key in lay.keys):
            continue
        inhibit = int(getattr(lay.pdo_map, "inhibit_time", None) or 0)
        if best is None or (inhibit, lay.number) > best:
            best = (inhibit, lay.number)
    return None if best is None else best[1]


@dataclass(frozen=True)
class AlignedRow:
    """One row: the values of one publish of the device.

    :ivar time: the sample's time (the CAN time stamp of the group's first frame).
    :ivar tpdos: the TPDOs of this publish.
    :ivar held: TPDO number -> seconds since its last frame, for the TPDOs not in this
        publish (their values did not change: change of state), or ``None`` for values read
        by SDO at the start, before their TPDO came.
    :ivar data: all values (as a :class:`ProcessData`).
    """

    time: float
    tpdos: tuple[int, ...]
    held: Mapping[int, float | None]
    data: ProcessData
    spread: float = 0.0
    #: TPDO number -> seconds after the anchor, for frames of this publish that came after
    #: it (held back by their inhibit time).
    late: Mapping[int, float] = field(default_factory=dict)


@dataclass
class _Group:
    first: float
    last_number: int
    frames: list[TpdoFrame] = field(default_factory=list)


@dataclass
class _Pending:
    """A row waiting for the frames its publish still owes: TPDO number -> deadline."""

    group: tuple[int, ...]
    anchor: TpdoFrame
    first: float
    values: dict[ObjectKey, tuple[Sample, int]]
    waiting: dict[int, float]
    late: dict[int, float] = field(default_factory=dict)


class SampleAligner:
    """Groups TPDO frames into publishes and makes the rows (see the module's docstring).

    Fed on the notifier thread (:meth:`on_frame` is a process image listener), flushed by the
    caller's thread (:meth:`flush`); the rows go to ``sink``, in order."""

    def __init__(self, anchor: int | None, sink: Callable[[AlignedRow], None], *,
                 gap: float = BURST_GAP, seed: ProcessData | None = None,
                 numbers: Mapping[int, int] | None = None,
                 inhibits: Mapping[int, float] | None = None) -> None:
        """``seed``: the values known before the first frame (``numbers``: TPDO number by
        COB-ID, for those that came by TPDO; the others count as read by SDO).
        ``inhibits``: inhibit time (s) by TPDO number, of those a row may wait for."""
        self.anchor = anchor
        self._sink = sink
        self._gap = gap
        self._inhibits = dict(inhibits or {})
        self._lock = threading.Lock()
        self._group: _Group | None = None
        self._held: dict[ObjectKey, tuple[Sample, int]] = {}  # key -> sample, TPDO number
        self._last_frame: dict[int, float] = {}
        self._pending: list[_Pending] = []
        for key, sample in ({} if seed is None else seed.samples).items():
            number = (numbers or {}).get(sample.cob_id, 0) if sample.seq > 0 else 0
            self._held[key] = (sample, number)
            if number:
                self._last_frame[number] = max(self._last_frame.get(number, 0.0),
                                               sample.timestamp)

    def on_frame(self, frame: TpdoFrame) -> None:
        with self._lock:
            self._expire(frame.timestamp)
            group = self._group
            if group is None or frame.number <= group.last_number \
                    or frame.timestamp - group.first > self._gap:
                group = self._group = _Group(frame.timestamp, frame.number)
            group.frames.append(frame)
            group.last_number = frame.number
            sample_of = {key: (Sample(value, frame.timestamp, frame.received, frame.seq,
                                      frame.cob_id), frame.number)
                         for key, value in frame.values.items()}
            for pending in self._pending:
                if frame.timestamp <= pending.waiting.pop(frame.number, -math.inf):
                    pending.values.update(sample_of)
                    pending.late[frame.number] = frame.timestamp - pending.anchor.timestamp
            self._held.update(sample_of)
            self._last_frame[frame.number] = frame.timestamp
            if self.anchor is None or frame.number == self.anchor:
                self._pending.append(self._start_row(group, frame))
            self._emit()

    def flush(self, now: float) -> None:
        """Emit the rows whose waits ended before ``now`` (the frames' clock)."""
        with self._lock:
            self._expire(now)
            self._emit()

    def _start_row(self, group: _Group, anchor: TpdoFrame) -> _Pending:
        """A row for ``anchor``. A TPDO not in its burst whose inhibit time held it back
        (its last frame is younger than that) still owes this publish's values: it sends them
        when the inhibit time runs out, before the next publish. The row waits for that frame
        until then (plus :data:`LATE_MARGIN`, less than :data:`BURST_GAP`: a frame of the
        next publish comes later); if none comes, the values did not change."""
        in_group = tuple(f.number for f in group.frames)
        waiting: dict[int, float] = {}
        for number, inhibit in self._inhibits.items():
            last = self._last_frame.get(number)
            if number in in_group or last is None:
                continue
            age = anchor.timestamp - last
            if age < inhibit:
                waiting[number] = anchor.timestamp + inhibit - age + LATE_MARGIN
        return _Pending(in_group, anchor, group.first, dict(self._held), waiting)

    def _expire(self, now: float) -> None:
        for pending in self._pending:
            for number in [n for n, deadline in pending.waiting.items() if deadline < now]:
                del pending.waiting[number]

    def _emit(self) -> None:
        while self._pending and not self._pending[0].waiting:
            self._sink(self._row(self._pending.pop(0)))

    def _row(self, pending: _Pending) -> AlignedRow:
        anchor = pending.anchor
        tpdos = (*pending.group, *sorted(pending.late))
        held: dict[int, float | None] = {}
        for sample, number in pending.values.values():
            if number not in tpdos:
                held[number] = None if number == 0 else \
                    round(max(0.0, anchor.timestamp - sample.timestamp), 3)
        data = ProcessData({key: sample for key, (sample, _) in pending.values.items()},
                           anchor.seq, anchor.received)
        return AlignedRow(pending.first, tpdos, held, data,
                          spread=anchor.timestamp - pending.first,
                          late={n: round(t, 4) for n, t in pending.late.items()})


# -- output ---------------------------------------------------------------------------------
def _num(value: float | None, fmt: str = "7.2f") -> str:
    return "-" * len(format(0.0, fmt)) if value is None else format(value, fmt)


def _name(value: object) -> str:
    name = getattr(value, "name", None)
    return "-" if name is None else str(name)


def _source(value: object) -> str:
    return _name(value).lower() if value is not None else "-"


def _held_text(held: Mapping[int, float | None]) -> str:
    parts = [f"TPDO{n} read at start" if age is None else f"TPDO{n} {age:.2f} s"
             for n, age in sorted(held.items()) if n]
    if 0 in held:
        parts.append("some values read by SDO at start")
    return ", ".join(parts) or "none"


def row_record(t: float, row: AlignedRow, estimates: TwinEstimates | None,
               estimates_age: float | None) -> dict[str, Any]:
    """One NDJSON line of ``monitor --json``."""
    d = row.data

    def flags(value: object) -> list[str] | None:
        names = getattr(value, "names", None)
        return None if names is None else list(names())

    return {
        "t": round(t, 3), "sample_time": row.time, "state": _name(d.state),
        "position": d.position, "position_source": _source(d.position_source),
        "twin_position": d.twin_position,
        "torque": d.torque, "torque_source": _source(d.torque_source),
        "twin_torque": d.twin_torque,
        "position_flags": flags(d.position_flags), "torque_flags": flags(d.torque_flags),
        "sample": {"tpdos": list(row.tpdos), "spread_ms": round(row.spread * 1000, 2),
                   "late_ms": {f"TPDO{n}": round(t * 1000, 2) for n, t in row.late.items()},
                   "held": {f"TPDO{n}" if n else "sdo": age for n, age in row.held.items()}},
        "estimates": None if estimates is None else estimates.to_dict(),
        "estimates_age": None if estimates_age is None else round(estimates_age, 3),
    }


def _estimates_lines(e: TwinEstimates | None, age: float | None) -> list[str]:
    if e is None:
        return ["estimates -"]
    when = "" if age is None else f"  [read {age:.1f} s ago]"
    return [f"eta open {e.eta_open.value:.3f} (var {e.eta_open.variance:.2g})  "
            f"eta close {e.eta_close.value:.3f} (var {e.eta_close.variance:.2g}){when}",
            f"Coulomb {e.coulomb_friction.value:.1f} Nm (var {e.coulomb_friction.variance:.3g})"
            f"  process torque {e.process_torque_bias.value:.1f} Nm "
            f"(var {e.process_torque_bias.variance:.3g})"]


def _plain_row(t: float, row: AlignedRow, e: TwinEstimates | None) -> str:
    d = row.data
    est = "-" if e is None else (
        f"{e.eta_open.value:.3f}/{e.eta_open.variance:.2g} "
        f"{e.eta_close.value:.3f}/{e.eta_close.variance:.2g} "
        f"{e.coulomb_friction.value:.1f}/{e.coulomb_friction.variance:.3g} "
        f"{e.process_torque_bias.value:.1f}/{e.process_torque_bias.variance:.3g}")
    return (f"{t:8.2f}  {_name(d.state):<13} {_num(d.position)} {_num(d.twin_position)} "
            f"{_source(d.position_source):<6} {_num(d.torque, '8.1f')} "
            f"{_num(d.twin_torque, '8.1f')} {_source(d.torque_source):<6}  {est}")


PLAIN_HEADER = (f"{'time':>8}  {'state':<13} {'pos deg':>7} {'twin':>7} {'source':<6} "
                f"{'torq Nm':>8} {'twin':>8} {'source':<6}  estimates value/variance: eta "
                "open, eta close, Coulomb Nm, process Nm")


class MonitorView:
    """Writes the rows: redrawn in place on a terminal (ANSI: cursor up, clear line; no
    curses), plain lines otherwise, NDJSON with ``as_json``."""

    def __init__(self, out: TextIO, *, as_json: bool, tty: bool | None = None,
                 title: str = "") -> None:
        self.out = out
        self.as_json = as_json
        self.tty = (out.isatty() if tty is None else tty) and not as_json
        self.title = title
        self._drawn = 0  # lines of the block last drawn (terminal)
        self._emcy: list[str] = []
        self.rows = 0

    def start(self) -> None:
        if self.as_json:
            return
        if not self.tty:
            self._write(f"# {self.title}\n# twin torque: {TWIN_TORQUE_NOTE}\n{PLAIN_HEADER}\n")

    def row(self, t: float, row: AlignedRow, estimates: TwinEstimates | None,
            estimates_age: float | None) -> None:
        self.rows += 1
        if self.as_json:
            self._write(json.dumps(row_record(t, row, estimates, estimates_age)) + "\n")
        elif self.tty:
            self._redraw(self._block(t, row, estimates, estimates_age))
        else:
            self._write(_plain_row(t, row, estimates) + "\n")

    def emcy(self, t: float, rec: EmcyRecord) -> None:
        if self.as_json:
            self._write(json.dumps({"t": round(t, 3), "emcy": rec.to_dict()}) + "\n")
        elif self.tty:
            self._emcy = [*self._emcy[-2:], f"{t:8.2f} s  {rec}"]
        else:
            self._write(f"{t:8.2f}  {rec}\n")

    def done(self) -> None:
        if self.tty and self._drawn:
            self._write("\n")

    def _block(self, t: float, row: AlignedRow, e: TwinEstimates | None,
               age: float | None) -> list[str]:
        d = row.data
        tpdos = "+".join(f"TPDO{n}" for n in row.tpdos) + "".join(
            f" (TPDO{n} {t * 1000:.1f} ms later)" for n, t in row.late.items())
        return [
            f"{t:7.2f} s  row {self.rows}  (Ctrl-C stops)  {self.title}",
            f"state {_name(d.state):<14} sample: {tpdos} of one publish; held: "
            f"{_held_text(row.held)}",
            f"{'':10}{'reported':>10}  {'source':<7}{'twin':>10}   sensor flags",
            f"position {_num(d.position, '10.2f')}  {_source(d.position_source):<7}"
            f"{_num(d.twin_position, '10.2f')} deg  {_flags(d.position_flags)}",
            f"torque   {_num(d.torque, '10.1f')}  {_source(d.torque_source):<7}"
            f"{_num(d.twin_torque, '10.1f')} Nm   {_flags(d.torque_flags)}",
            *_estimates_lines(e, age),
            f"note: {TWIN_TORQUE_NOTE}",
            *(self._emcy or ["no EMCY"]),
        ]

    def _redraw(self, lines: list[str]) -> None:
        """Move up over the last block and write this one, each line cleared first. Every
        line is made to fit the terminal's width: a wrapped line would throw the count of
        lines to move up over off."""
        width = max(20, shutil.get_terminal_size((100, 24)).columns - 1)
        lines = [part for line in lines
                 for part in (textwrap.wrap(line, width, subsequent_indent="      ")
                              if line.startswith("note:") else [line[:width]])]
        up = f"\x1b[{self._drawn}F" if self._drawn else ""
        body = "".join(f"\x1b[2K{line}\n" for line in lines)
        self._write(up + body + ("\x1b[J" if len(lines) < self._drawn else ""))
        self._drawn = len(lines)

    def _write(self, text: str) -> None:
        self.out.write(text)
        self.out.flush()


def _flags(value: object) -> str:
    names = getattr(value, "names", None)
    return "-" if names is None else (",".join(names()) or "ok")


@dataclass
class EstimateClock:
    """When the monitor reads the estimates again: at the start, on a change of state, and
    every :data:`ESTIMATE_REFRESH` s while the valve moves."""

    refresh: float = ESTIMATE_REFRESH
    last_read: float = -math.inf
    last_state: State | None = None

    def due(self, now: float, state: State | None) -> bool:
        if math.isinf(self.last_read) or state != self.last_state:
            return True
        return state in _MOVING and now - self.last_read >= self.refresh

    def read(self, now: float, state: State | None) -> None:
        self.last_read, self.last_state = now, state


#: Items of the monitor's queue: a row or an EMCY, from the notifier thread.
MonitorEvent = AlignedRow | EmcyRecord

#: How often a row that waits for a late frame is looked at (s).
FLUSH_CYCLE = 0.02
#: Seconds without any TPDO after which the monitor says so (once).
NO_TPDO_WARNING = 2.0


@dataclass
class MonitorLimits:
    """What ends the monitor: ``duration`` s, ``count`` rows (``None``: no limit), and at
    most one row per ``interval`` s."""

    duration: float | None = None
    count: int | None = None
    interval: float = 0.0


class _Clock:
    """Times of the rows: the frames' time stamps (the wall clock) since the start, or the
    monotonic clock for a bus that does not stamp its frames."""

    def __init__(self) -> None:
        self.wall = time.time()
        self.mono = time.monotonic()

    def since_start(self, row: AlignedRow) -> float:
        if row.time > 1e6:  # a wall-clock time stamp
            return row.time - self.wall
        return time.monotonic() - self.mono


def run_monitor(master: SvaMaster, view: MonitorView, limits: MonitorLimits, *,
                start: bool = True) -> None:
    """Show rows until ``limits`` (or Ctrl-C). The node is sent NMT start first (``start``)
    but not waited for: the first row comes with the first anchor frame."""
    if start:
        master.nmt("start")
    layouts = master.tpdo_layouts()
    number_of = {lay.cob_id: lay.number for lay in layouts}
    seed = master.snapshot(fill_missing=True)  # what TPDO2 has not brought yet, by SDO
    events: queue.SimpleQueue[MonitorEvent] = queue.SimpleQueue()
    inhibits = {lay.number: int(getattr(lay.pdo_map, "inhibit_time", None) or 0) * 1e-4
                for lay in layouts}  # CiA 301: in 100 us
    aligner = SampleAligner(anchor_tpdo(layouts), events.put, seed=seed, numbers=number_of,
                            inhibits=inhibits)
    clock, estimates = _Clock(), EstimateClock()
    est: TwinEstimates | None = None
    end = math.inf if limits.duration is None else clock.mono + limits.duration
    master.add_emcy_callback(events.put)
    master.process_image.add_listener(aligner.on_frame)
    # At rest the anchor (TPDO3, the twin) comes only with its event timer, once a second:
    # asked for now by remote request, with the TPDOs before it (asked in TPDO order and
    # answered as each request arrives, with the payload taken then, so the answers group
    # as one burst), the first row shows the moment the monitor started instead of coming
    # up to a second later. A request inside a TPDO's inhibit time is answered when it ends.
    master.request_tpdos()
    view.start()
    last_row, warned = -math.inf, False
    try:
        while (limits.count is None or view.rows < limits.count) \
                and (now := time.monotonic()) < end:
            try:
                event = events.get(timeout=min(FLUSH_CYCLE, end - now))
            except queue.Empty:
                aligner.flush(time.time())  # a row waiting for a frame that did not come
                if not warned and view.rows == 0 and now - clock.mono > NO_TPDO_WARNING:
                    warned = True
                    logger.warning("no TPDO row from node 0x%02X within %g s (node not "
                                   "OPERATIONAL?)", master.node_id, NO_TPDO_WARNING)
                continue
            if isinstance(event, EmcyRecord):
                view.emcy(time.monotonic() - clock.mono, event)
                continue
            if estimates.due(now, event.data.state):
                est = master.estimates()
                estimates.read(time.monotonic(), event.data.state)
            if now - last_row < limits.interval:
                continue
            last_row = now
            view.row(clock.since_start(event), event, est,
                     time.monotonic() - estimates.last_read)
    except KeyboardInterrupt:
        pass
    finally:
        master.process_image.remove_listener(aligner.on_frame)
        master.remove_emcy_callback(events.put)
        view.done()
