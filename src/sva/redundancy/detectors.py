"""Sensor fault detectors. Each returns a :class:`Verdict` per :class:`Observation`.

OK is positive evidence that the sensor works (used to switch back from the twin); UNKNOWN means
the detector cannot tell from this sample yet (a sample is vouched for only when no detector is
UNKNOWN); IDLE means the detector has no opinion in this situation (e.g. a test that applies
only at rest, while the valve moves): it neither blocks a sample nor counts as evidence.
When a detector returns FAULT, its :attr:`onset` is its estimate of when the fault began (what
the firmware undoes estimation and anchoring back to).

* :class:`StuckAtDetector` - the paper's detector (after Liu et al.): over a sliding window the
  signal is flat (its range is below a few ADC quanta: a live transmitter always shows its noise),
  or it does not follow a motion the twin says is happening.
* :class:`OutOfRangeDetector` - the reading is outside the physically possible range (0 V / open
  circuit reads the bottom of the range) for ``debounce`` consecutive samples.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any, Final, NamedTuple


class Verdict(IntEnum):
    OK = 0
    UNKNOWN = 1
    FAULT = 2
    IDLE = 3


#: The members as module constants, for the detectors here and in sva.redundancy.residual and
#: the manager: every detector returns one every period, and an enum member looked up on its
#: class costs ~75 ns in CPython 3.11 (a module constant ~6 ns).
#: (Final: a compiled build keeps them in C statics, not in the module's dict.)
OK: Final = Verdict.OK
UNKNOWN: Final = Verdict.UNKNOWN
FAULT: Final = Verdict.FAULT
IDLE: Final = Verdict.IDLE


class Observation(NamedTuple):
    """One sample of a redundant measurement with what the firmware knows around it."""

    t: float
    value: float  # the sensor's reading
    reference: float = 0.0  # what the stuck-at motion check compares with (twin path)
    twin: float = 0.0  # the twin's value of the same quantity
    twin_sigma: float = float("inf")  # std of the twin's (systematic) error; inf: unknown
    at_rest: bool = False  # the valve is at rest and settled: the true value is constant
    steady: bool = True  # the true value changes smoothly now (no torque step at a start)
    #: Std (unit/s) of the twin's rate error; inf: the twin's rate is not comparable now
    #: (not in steady motion, twin not trained, load not as modelled).
    twin_rate_sigma: float = float("inf")


class Detector:
    """What a sensor channel runs on every sample (sva.redundancy.manager.SensorChannel).

    A base class rather than a protocol: a compiled build calls :meth:`update` of every
    detector every period, through the class's method table instead of a lookup by name."""

    #: When the fault began, as estimated when :meth:`update` last returned FAULT.
    onset: float

    def update(self, obs: Observation) -> Verdict:
        raise NotImplementedError

    def reset(self) -> None:
        raise NotImplementedError


class StuckAtDetector(Detector):
    """Flat-line or no-motion detection over a sliding time window."""

    def __init__(self, window: float, flat_threshold: float, *, min_motion: float = 0.0,
                 follow_ratio: float = 0.2) -> None:
        """``flat_threshold``: max-min below this is a flat line (engineering units).

        ``min_motion`` > 0 enables the motion check: when the reference (twin) moves by at least
        that much over the window, the sensor must move by ``follow_ratio`` of it.
        """
        self.window = window
        self.flat_threshold = flat_threshold
        self.min_motion = min_motion
        self.follow_ratio = follow_ratio
        self.onset = 0.0
        # The window's samples and its monotonic max and min queues: lists whose items before
        # a head index have left the window (a compiled build indexes and appends to a list
        # natively; a deque's methods it calls by name). Compacted now and then (_COMPACT).
        self._buf: list[tuple[float, float, float]] = []
        self._max: list[tuple[float, float]] = []
        self._min: list[tuple[float, float]] = []
        self._buf_head = self._max_head = self._min_head = 0

    def reset(self) -> None:
        self._buf.clear()
        self._max.clear()
        self._min.clear()
        self._buf_head = self._max_head = self._min_head = 0

    def update(self, obs: Observation) -> Verdict:
        t, value, reference = obs.t, obs.value, obs.reference
        buf = self._buf
        buf.append((t, value, reference))
        # Monotonic queues give the window's max and min in O(1) amortised.
        hi, lo = self._max, self._min
        hi_head, lo_head = self._max_head, self._min_head
        item = (t, value)  # one tuple for both (immutable)
        while len(hi) > hi_head and hi[-1][1] <= value:
            hi.pop()
        hi.append(item)
        while len(lo) > lo_head and lo[-1][1] >= value:
            lo.pop()
        lo.append(item)
        window = self.window
        horizon = t - window - 1e-9
        head = self._buf_head
        while buf[head][0] < horizon:  # (the newest item, this one, is inside)
            head += 1
        while hi[hi_head][0] < horizon:
            hi_head += 1
        while lo[lo_head][0] < horizon:
            lo_head += 1
        first = buf[head]  # the window's oldest sample (the newest is this one)
        self._buf_head = _compact(buf, head)
        self._max_head = _compact(hi, hi_head)
        self._min_head = _compact(lo, lo_head)
        if t - first[0] < window - 1e-9:
            return UNKNOWN  # window not full yet
        self.onset = first[0]
        if hi[self._max_head][1] - lo[self._min_head][1] <= self.flat_threshold:  # the spread
            return FAULT
        if self.min_motion > 0.0:
            ref_motion = abs(reference - first[2])
            if ref_motion >= self.min_motion:
                moved = abs(value - first[1])
                return FAULT if moved < self.follow_ratio * ref_motion else OK
        return OK


#: A queue's items that have left the window are dropped once there are this many and at
#: least as many as there are live ones (amortised O(1) per sample, bounded memory).
_COMPACT: Final = 64


def _compact(items: list[Any], head: int) -> int:
    """Drop ``items[:head]`` (left the window) when enough have gathered; the new head."""
    if head < _COMPACT or 2 * head < len(items):
        return head
    del items[:head]
    return 0


class OutOfRangeDetector(Detector):
    """Reading outside [lo, hi] for ``debounce`` consecutive samples."""

    def __init__(self, lo: float, hi: float, debounce: int) -> None:
        self.lo = lo
        self.hi = hi
        self.debounce = debounce
        self._count = 0
        self._first = 0.0
        self.onset = 0.0

    def reset(self) -> None:
        self._count = 0

    def update(self, obs: Observation) -> Verdict:
        if self.lo <= obs.value <= self.hi:
            self._count = 0
            return OK
        if self._count == 0:
            self._first = obs.t
        self._count += 1
        if self._count >= self.debounce:
            self.onset = self._first
            return FAULT
        return UNKNOWN
