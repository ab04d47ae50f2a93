"""Progress of a long simulation on stderr (never stdout: ``--json`` output stays clean).

On a terminal one line is redrawn in place (percent, simulated time, real-time factor, ETA);
into a file or a pipe a plain line is written at every 10 % step. Nothing is shown before
``delay`` seconds of wall time have passed, so a run that ends sooner stays silent (the issue:
progress on anything over about 2 s). The clock is injectable: tests drive it, nothing sleeps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import IO

#: Wall seconds before anything is shown.
DELAY_S = 2.0
#: Wall seconds between redraws on a terminal.
REDRAW_S = 0.2


def _clock_text(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = max(0.0, seconds)
    if seconds < 60.0:
        return f"{seconds:.0f} s"
    minutes, sec = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {sec:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


class Progress:
    """Progress of ``total`` units (simulated seconds of a run, or runs of a sweep).

    ``simulated`` (for a sweep) gives the simulated seconds done so far, for the real-time
    factor; for a run the units are simulated seconds themselves.
    """

    def __init__(self, label: str, total: float, stream: IO[str] | None, *,
                 unit: str = "s", clock: Callable[[], float] = time.monotonic,
                 delay: float | None = None, tty: bool | None = None) -> None:
        self.label = label
        self.total = total
        self.stream = stream
        self.unit = unit
        self._clock = clock
        self.delay = DELAY_S if delay is None else delay
        self.tty = bool(stream is not None and (stream.isatty() if tty is None else tty))
        self._t0 = clock()
        self._last_draw = -math.inf
        self._next_step = 1  # the next 10 % step a plain line is written at
        self.shown = False  # anything written yet
        self.done = 0.0
        self.simulated = 0.0

    def text(self, now: float) -> str:
        """The progress line (without line ending)."""
        elapsed = now - self._t0
        frac = self.done / self.total if self.total > 0 else 1.0
        sim = self.done if self.unit == "s" else self.simulated
        rtf = f"{sim / elapsed:.0f}x real time" if elapsed > 0.0 and sim > 0.0 else "-"
        eta = elapsed / frac * (1.0 - frac) if frac > 0.0 else math.inf
        if self.unit == "s":
            what = f"{self.done:.0f}/{self.total:.0f} s simulated"
        else:
            what = f"{self.done:.0f}/{self.total:.0f} {self.unit}, {sim / 3600.0:.2f} h simulated"
        return (f"{self.label}: {100.0 * frac:3.0f} %  {what}  {rtf}  "
                f"ETA {_clock_text(eta)}")

    def update(self, done: float, simulated: float | None = None) -> None:
        """``done`` units so far (and the simulated seconds, for a sweep)."""
        self.done = done
        if simulated is not None:
            self.simulated = simulated
        if self.stream is None:
            return
        now = self._clock()
        if now - self._t0 < self.delay:
            return
        if self.tty:
            if now - self._last_draw >= REDRAW_S:
                self._last_draw = now
                self.stream.write("\r" + self.text(now) + "\x1b[K")
                self.stream.flush()
                self.shown = True
            return
        step = math.floor(10.0 * done / self.total + 1e-9) if self.total > 0 else 10
        if step >= self._next_step:
            self._next_step = step + 1
            self.stream.write(self.text(now) + "\n")
            self.stream.flush()
            self.shown = True

    def finish(self, summary: str | None = None) -> None:
        """The end: a terminal's line is redrawn a last time (or as ``summary``) and ended,
        if anything was shown."""
        if self.stream is None or not self.shown:
            return
        if self.tty:  # a plain stream has had its 100 % line
            self.stream.write("\r" + (summary or self.text(self._clock())) + "\x1b[K\n")
            self.stream.flush()
