"""A CAN line with wire time: frame times, arbitration, transmit queues, load and latency.

A pure model, driven by the clock its caller passes in (``now`` in seconds, monotonic): no
thread, no sleep, so a fake clock gives deterministic results.

* Each frame occupies the line for :func:`~sva.bus.bitrate.frame_bits` bits (exact bit
  stuffing, interframe space included) at the line's bit rate.
* Each sender keeps one FIFO transmit buffer per CAN identifier it sends, of ``queue_limit``
  frames, and all its buffers' heads take part in arbitration. A CANopen device sends each
  COB-ID from an object of its own (CANopenNode: one ``CO_CANtx`` buffer per TPDO, heartbeat,
  SDO server, EMCY), and a sender here may be many devices (a NodeSet, ``svanode --node-id
  1-12``, is one hub client): a buffer per identifier gives each device its own, whoever
  hosts it, and keeps the frames of one COB-ID (SDO segments) in order. The frames of one
  sender are bounded as well (``sender_limit``). A frame that does not fit is dropped and
  counted; see "Why these buffers" below.
* When the line goes idle, the highest-priority identifier among the queued heads wins
  (bitwise arbitration: a dominant 0 beats a recessive 1; a standard frame beats an extended
  one of the same base identifier, a data frame the remote request of the same identifier);
  equal identifiers, which only a broken network has, go in the order they were queued. A
  frame that finds the line idle starts at once.
* :meth:`Line.stats` reports the bus load and frames/s over the last ``window`` seconds, and
  the latency (from :meth:`Line.submit` to the end of the frame on the wire: queueing plus
  transmission) per COB-ID class: median, 99th percentile and maximum over the last
  ``latency_samples`` frames of the class.

Why these buffers: a real device does not lose a frame because the line is busy for a
moment. Its controller keeps the frame until it wins arbitration, and the software in front
of it either waits (a blocking write), keeps the newest value per object (CANopenNode marks
the buffer full and reports ``CO_CAN_ERRTX_OVERFLOW`` only when a second frame comes for an
object whose last one has not left) or queues (SocketCAN: ``txqueuelen`` 10 per interface by
default, ENOBUFS when full). A hub client cannot be made to wait (python-can-remote has no
flow control), so the buffers stand in for the waiting: with ``queue_limit`` frames per
identifier, a frame is dropped only when one COB-ID has been offered faster than the line
gives it for ``queue_limit`` frames in a row, that is when a real device would have reported
a transmit overflow for a while. One FIFO per client, which this model had first, put the
twelve nodes of a NodeSet behind one queue: their frames, offered in the same loop step,
waited behind each other (no arbitration between them) and overflowed a 64-frame queue at
45 % load, a loss no real line of twelve devices has.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any

from sva.bus.bitrate import frame_bits
from sva.profile import cob

#: Default transmit buffer per sender and identifier, in frames: a few TPDO periods of
#: congestion, and an SDO block sub-block of up to 127 segments, which a client sends
#: back to back (CiA 301 block transfer), fit whole.
DEFAULT_QUEUE_LIMIT = 128
#: Default bound on the frames one sender has waiting over all its identifiers (so a client
#: that spreads frames over many identifiers cannot hold the hub's memory).
DEFAULT_SENDER_LIMIT = 2048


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
    priority: tuple[int, int, int, int]


def arbitration_key(can_id: int, extended: bool = False,
                    remote: bool = False) -> tuple[int, int, int, int]:
    """What bitwise arbitration compares, smallest first: the 11-bit base identifier, then
    SRR/IDE (a standard frame's dominant RTR/IDE beat an extended frame's recessive SRR/IDE),
    the 18 identifier extension bits, then RTR (a data frame beats a remote request)."""
    if extended:
        return (can_id >> 18, 1, can_id & 0x3FFFF, int(remote))
    return (can_id, 0, 0, int(remote))


class Line:
    """One CAN line at ``bitrate`` bit/s (see the module docstring).

    :param bitrate: bits per second (CiA 301 rates are 10 k .. 1 M; any positive one works).
    :param queue_limit: frames one sender may have waiting for one identifier (the transmit
        buffer of that COB-ID).
    :param sender_limit: frames one sender may have waiting over all its identifiers
        (default: :data:`DEFAULT_SENDER_LIMIT`, or ``queue_limit`` if that is more).
    :param window: seconds over which load and frames/s are measured.
    :param latency_samples: latencies kept per COB-ID class for the percentiles.
    """

    def __init__(self, bitrate: int, *, queue_limit: int = DEFAULT_QUEUE_LIMIT,
                 sender_limit: int | None = None, window: float = 1.0,
                 latency_samples: int = 4096) -> None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
            raise ValueError(f"bitrate must be a positive integer (bit/s), not {bitrate!r}")
        if queue_limit < 1:
            raise ValueError(f"queue_limit must be >= 1, not {queue_limit}")
        if sender_limit is None:
            sender_limit = max(DEFAULT_SENDER_LIMIT, queue_limit)
        if sender_limit < queue_limit:
            raise ValueError(f"sender_limit must be >= queue_limit, not {sender_limit}")
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, not {window}")
        self.bitrate = bitrate
        self.queue_limit = queue_limit
        self.sender_limit = sender_limit
        self.window = window
        # (sender, identifier, extended) -> its transmit buffer; only non-empty ones are kept
        self._queues: dict[tuple[Hashable, int, bool], deque[_Queued]] = {}
        self._pending: dict[Hashable, int] = {}  # frames waiting per sender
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
               *, extended: bool = False, remote: bool = False, frame: Any = None) -> bool:
        """Queue a frame of ``sender`` at ``now`` (``remote``: a remote request); False if
        the sender's buffer for that identifier, or all its buffers together, were full (the
        frame is dropped and counted). ``frame`` is handed back in the :class:`Delivery`.

        :raises ValueError: for a frame that cannot exist (see :func:`frame_bits`), or a
            clock that went back.
        """
        bits = frame_bits(can_id, dlc, data, extended, remote=remote)
        self._advance(now)
        key = (sender, can_id, extended)
        q = self._queues.get(key)
        pending = self._pending.get(sender, 0)
        if (q is not None and len(q) >= self.queue_limit) or pending >= self.sender_limit:
            self.dropped += 1
            self._dropped_by[sender] = self._dropped_by.get(sender, 0) + 1
            return False
        if q is None:
            q = self._queues[key] = deque()
        self._pending[sender] = pending + 1
        q.append(_Queued(frame, sender, can_id, bits, now, next(self._seq),
                         arbitration_key(can_id, extended, remote)))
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
        if not self._queues:
            return
        key, q = min(self._queues.items(), key=lambda kq: (kq[1][0].priority, kq[1][0].seq))
        winner = q.popleft()
        if not q:
            del self._queues[key]
        left = self._pending[winner.sender] - 1
        if left:
            self._pending[winner.sender] = left
        else:
            del self._pending[winner.sender]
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
        keys = [k for k in self._queues if k[0] == sender]
        self._pending.pop(sender, None)
        return sum(len(self._queues.pop(k)) for k in keys)


def _summary(values: list[float], worst: float) -> Latency:
    values.sort()
    n = len(values)

    def pct(p: float) -> float:
        return values[min(n - 1, max(0, round(p * (n - 1))))]

    return Latency(count=n, p50=pct(0.50), p99=pct(0.99), max=worst)
