"""A CAN line with wire time: frame times, arbitration, transmit queues, load and latency.

A pure model, driven by the clock its caller passes in (``now`` in seconds, monotonic): no
thread, no sleep, so a fake clock gives deterministic results.

* Each frame occupies the line for :func:`~sva.bus.bitrate.frame_bits` bits (exact bit
  stuffing, interframe space included) at the line's bit rate.
* Each sender (a CAN controller) has a FIFO transmit queue of ``queue_limit`` frames; a frame
  that does not fit is dropped and counted (a real driver refuses it: ENOBUFS on SocketCAN).
  Only the head of each queue takes part in arbitration, as with a controller that sends its
  frames in order.
* When the line goes idle, the lowest identifier among the queued heads wins (bitwise
  arbitration: a dominant 0 beats a recessive 1); equal identifiers, which only a broken
  network has, go in the order they were queued. A frame that finds the line idle starts at
  once.
* :meth:`Line.stats` reports the bus load and frames/s over the last ``window`` seconds, and
  the latency (from :meth:`Line.submit` to the end of the frame on the wire: queueing plus
  transmission) per COB-ID class: median, 99th percentile and maximum over the last
  ``latency_samples`` frames of the class.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any

from sva.bus.bitrate import frame_bits
from sva.profile import cob

#: Default transmit queue per sender, in frames (SocketCAN's default txqueuelen is 10; a
#: CANopen stack usually queues more in software).
DEFAULT_QUEUE_LIMIT = 64


def cob_class(can_id: int) -> str:
    """The CANopen service of a COB-ID under the pre-defined connection set."""
    if can_id == cob.NMT:
        return "NMT"
    if can_id == cob.SYNC:
        return "SYNC"
    if can_id in (cob.LSS_SLAVE, cob.LSS_MASTER):
        return "LSS"
    function = can_id & 0x780
    if function == cob.EMCY_BASE:
        return "EMCY"
    for n, base in enumerate(cob.TPDO_BASE, 1):
        if function == base:
            return f"TPDO{n}"
    for n, base in enumerate(cob.RPDO_BASE, 1):
        if function == base:
            return f"RPDO{n}"
    if function == cob.SDO_TX_BASE:
        return "SDO-tx"
    if function == cob.SDO_RX_BASE:
        return "SDO-rx"
    if function == cob.HEARTBEAT_BASE:
        return "HEARTBEAT"
    return "other"


@dataclass(frozen=True)
class Delivery:
    """A frame that completed on the line: at ``end`` every other station has it."""

    frame: Any
    sender: Hashable
    can_id: int
    queued: float
    start: float
    end: float

    @property
    def latency(self) -> float:
        return self.end - self.queued


@dataclass(frozen=True)
class Latency:
    count: int
    p50: float
    p99: float
    max: float


@dataclass(frozen=True)
class LineStats:
    """What :meth:`Line.stats` reports; times in seconds, ``load`` as a fraction (1.0 = 100 %)."""

    bitrate: int
    window: float
    load: float
    frames_per_s: float
    frames: int
    bits: int
    dropped: int
    queued: int
    latency: dict[str, Latency] = field(default_factory=dict)
    dropped_by_sender: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "bitrate": self.bitrate, "window_s": self.window,
            "load_percent": round(100.0 * self.load, 2),
            "frames_per_s": round(self.frames_per_s, 2), "frames": self.frames,
            "bits": self.bits, "dropped": self.dropped, "queued": self.queued,
            "dropped_by_sender": dict(self.dropped_by_sender),
            "latency_ms": {k: {"count": v.count, "p50": round(v.p50 * 1e3, 3),
                               "p99": round(v.p99 * 1e3, 3), "max": round(v.max * 1e3, 3)}
                           for k, v in sorted(self.latency.items())},
        }

    def line(self) -> str:
        """One log line."""
        worst = max(self.latency.items(), key=lambda kv: kv[1].p99, default=None)
        lat = (f", worst p99 {worst[1].p99 * 1e3:.1f} ms ({worst[0]})" if worst else "")
        return (f"line {self.bitrate} bit/s: load {100.0 * self.load:.1f} %, "
                f"{self.frames_per_s:.0f} frames/s, {self.queued} queued, "
                f"{self.dropped} dropped{lat}")


@dataclass
class _Queued:
    frame: Any
    sender: Hashable
    can_id: int
    bits: int
    queued: float
    seq: int


class Line:
    """One CAN line at ``bitrate`` bit/s (see the module docstring).

    :param bitrate: bits per second (CiA 301 rates are 10 k .. 1 M; any positive one works).
    :param queue_limit: frames one sender may have waiting (its transmit queue).
    :param window: seconds over which load and frames/s are measured.
    :param latency_samples: latencies kept per COB-ID class for the percentiles.
    """

    def __init__(self, bitrate: int, *, queue_limit: int = DEFAULT_QUEUE_LIMIT,
                 window: float = 1.0, latency_samples: int = 4096) -> None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
            raise ValueError(f"bitrate must be a positive integer (bit/s), not {bitrate!r}")
        if queue_limit < 1:
            raise ValueError(f"queue_limit must be >= 1, not {queue_limit}")
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, not {window}")
        self.bitrate = bitrate
        self.queue_limit = queue_limit
        self.window = window
        self._queues: dict[Hashable, deque[_Queued]] = {}
        self._seq = itertools.count()
        self._current: _Queued | None = None
        self._start = 0.0
        self._busy_until = -float("inf")
        self._done: deque[Delivery] = deque()
        self._history: deque[tuple[float, float]] = deque()  # (start, end) within the window
        self._latency: dict[str, deque[float]] = {}
        self._latency_samples = latency_samples
        self._max_latency: dict[str, float] = {}
        self._now = -float("inf")
        self.frames = 0
        self.bits = 0
        self.dropped = 0
        self._dropped_by: dict[Hashable, int] = {}

    # -- the line ----------------------------------------------------------------------
    def submit(self, sender: Hashable, can_id: int, dlc: int, data: bytes | None, now: float,
               *, extended: bool = False, frame: Any = None) -> bool:
        """Queue a frame of ``sender`` at ``now``; False if its transmit queue was full (the
        frame is dropped and counted). ``frame`` is handed back in the :class:`Delivery`.

        :raises ValueError: for a frame that cannot exist (see :func:`frame_bits`), or a
            clock that went back.
        """
        bits = frame_bits(can_id, dlc, data, extended)
        self._advance(now)
        q = self._queues.setdefault(sender, deque())
        if len(q) >= self.queue_limit:
            self.dropped += 1
            self._dropped_by[sender] = self._dropped_by.get(sender, 0) + 1
            return False
        q.append(_Queued(frame, sender, can_id, bits, now, next(self._seq)))
        if self._current is None:
            self._arbitrate(now)
        return True

    def advance(self, now: float) -> list[Delivery]:
        """Run the line up to ``now``; the frames that completed since the last call, in
        the order they ended."""
        self._advance(now)
        done = list(self._done)
        self._done.clear()
        return done

    def next_event(self) -> float | None:
        """When the frame on the line ends (the next :meth:`advance` that delivers), or None
        when the line is idle."""
        return self._busy_until if self._current is not None else None

    @property
    def queued(self) -> int:
        """Frames waiting or on the line."""
        return sum(len(q) for q in self._queues.values()) + (self._current is not None)

    def _advance(self, now: float) -> None:
        if now < self._now:
            raise ValueError(f"the clock went back ({now} < {self._now})")
        self._now = now
        while self._current is not None and self._busy_until <= now:
            cur, end = self._current, self._busy_until
            self._current = None
            self._finish(cur, end)
            self._arbitrate(end)

    def _arbitrate(self, at: float) -> None:
        heads = [q[0] for q in self._queues.values() if q]
        if not heads:
            return
        winner = min(heads, key=lambda f: (f.can_id, f.seq))
        self._queues[winner.sender].popleft()
        self._current = winner
        self._start = at
        self._busy_until = at + winner.bits / self.bitrate

    def _finish(self, f: _Queued, end: float) -> None:
        self.frames += 1
        self.bits += f.bits
        self._history.append((self._start, end))
        while self._history[0][1] <= end - self.window:  # bounded without stats() calls
            self._history.popleft()
        d = Delivery(f.frame, f.sender, f.can_id, f.queued, self._start, end)
        self._done.append(d)
        cls = cob_class(f.can_id)
        samples = self._latency.setdefault(cls, deque(maxlen=self._latency_samples))
        samples.append(d.latency)
        self._max_latency[cls] = max(self._max_latency.get(cls, 0.0), d.latency)

    # -- statistics ----------------------------------------------------------------------
    def stats(self, now: float) -> LineStats:
        """Load and frames/s over ``[now - window, now]``, latencies, drops (runs the line up
        to ``now`` first; the deliveries stay for the next :meth:`advance`)."""
        self._advance(now)
        lo = now - self.window
        while self._history and self._history[0][1] <= lo:
            self._history.popleft()
        busy = sum(min(e, now) - max(s, lo) for s, e in self._history if e > lo)
        ended = sum(1 for _, e in self._history if lo < e <= now)
        if self._current is not None:
            busy += max(0.0, now - max(self._start, lo))
        latency = {cls: _summary(list(v), self._max_latency[cls])
                   for cls, v in self._latency.items() if v}
        return LineStats(
            bitrate=self.bitrate, window=self.window, load=min(1.0, busy / self.window),
            frames_per_s=ended / self.window, frames=self.frames, bits=self.bits,
            dropped=self.dropped, queued=self.queued, latency=latency,
            dropped_by_sender={str(k): v for k, v in self._dropped_by.items()})

    def forget(self, sender: Hashable) -> int:
        """A sender left the line: its waiting frames are thrown away (the one on the wire
        completes). Returns how many."""
        q = self._queues.pop(sender, None)
        return len(q) if q else 0


def _summary(values: list[float], worst: float) -> Latency:
    values.sort()
    n = len(values)

    def pct(p: float) -> float:
        return values[min(n - 1, max(0, round(p * (n - 1))))]

    return Latency(count=n, p50=pct(0.50), p99=pct(0.99), max=worst)
