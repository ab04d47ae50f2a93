"""The garbage collector and a process holding many nodes: start-up garbage collected before
the loop runs, the start-up heap frozen while it runs.

Building a node (its EDS imported into an object dictionary, the firmware, the world) leaves
tens of thousands of objects, part of them cyclic garbage; 12 nodes hold about 150 000. The
collector's generation-2 pass walks all of them: measured on this machine, a pass that found
the start-up garbage of a 12-node set ran on the loop thread 0.4 s after the start and held
it 132 ms (13 periods, overruns on every node), and any later full pass costs about 5 ms per
node's worth of objects. :func:`hold` runs that collection on the starting thread, before real
time begins, then moves every surviving object into the permanent generation
(:func:`gc.freeze`): later passes walk only what the loop allocates itself.

Frozen objects are never collected, so the freeze is counted: it is lifted
(:func:`gc.unfreeze`) when the last holder releases it, and the garbage of stopped node sets
becomes collectable again.

What the loop allocates is still collected, but not whenever an allocation trips the
collector's threshold: that may be in the middle of a period's steps, on the loop thread, and
measured with 64 nodes a young-generation pass held one period 0.8 ms and a generation-1 pass
4.5 ms (5 of the 10 worst periods of 1000). While the heap is held the collector's automatic
threshold is raised :data:`BACKSTOP` times, and the loop calls :func:`collect_in_slack` once
a period, when its steps are done, with the idle time left: it runs the generation the
generation counts call for (as the collector's thresholds count them; CPython's extra rule for
a full pass, a quarter of the long-lived objects new, is not visible from Python, so a full
pass may come sooner than it would by itself), if the idle time is enough for it. The raised
threshold stays a backstop: a loop with no slack, or no loop, is still collected, in passes
about :data:`BACKSTOP` times larger. The counts are the process's: with several loops in one
process (several sets, or nodes each on their own thread) one loop's idle time may be
another's step. From Python 3.14 the collector is incremental, with other thresholds, and
nothing here changes it.
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time

logger = logging.getLogger(__name__)

_lock = threading.Lock()
_holders = 0
#: While held, the automatic threshold is this many times the usual one (see the module doc).
BACKSTOP = 5
#: The idle time (s) a pass needs before :func:`collect_in_slack` starts it, by generation:
#: measured at 64 nodes, a young pass about 0.3 ms, generation 1 up to 4.5 ms.
SLACK_NEEDED = (0.002, 0.006, 0.006)
#: Whether the collector is the generational one this module steers (not 3.14's incremental).
_STEERED = sys.version_info < (3, 14)
#: The collector's thresholds when the first hold began (restored by the last release).
_thresholds: tuple[int, int, int] = gc.get_threshold()


def hold() -> None:
    """Collect now, then freeze the heap (until every :func:`hold` is :func:`release`\\ d)
    and raise the automatic threshold (:func:`collect_in_slack` collects instead)."""
    global _holders, _thresholds
    with _lock:
        t0 = time.perf_counter()
        found = gc.collect()
        gc.freeze()
        if _holders == 0 and _STEERED:
            _thresholds = gc.get_threshold()
            if _thresholds[0] > 0:  # 0: automatic collection is off, and stays so
                gc.set_threshold(_thresholds[0] * BACKSTOP, *_thresholds[1:])
        _holders += 1
        logger.debug("heap: %d unreachable object(s) collected in %.1f ms, %d frozen",
                     found, 1000 * (time.perf_counter() - t0), gc.get_freeze_count())


def release() -> None:
    """The end of one :func:`hold`; the last one unfreezes the heap."""
    global _holders
    with _lock:
        if _holders == 0:
            return
        _holders -= 1
        if _holders == 0:
            gc.unfreeze()
            if _STEERED:
                gc.set_threshold(*_thresholds)


def collect_in_slack(slack: float = math.inf) -> int:
    """In a loop's idle time (``slack`` seconds of it left): run the collection the generation
    counts call for now, if any (generation 0 past its threshold; 1 every tenth; 2 when
    generation 1 has passed its own that often) and if ``slack`` is enough for it
    (:data:`SLACK_NEEDED`: else the young generation alone, or nothing). Returns the generation
    run, or -1 for none. Without a hold, with automatic collection off (``gc.disable()`` or a
    threshold of 0) or on the incremental collector it does nothing."""
    if not _holders or not _STEERED or not gc.isenabled():
        return -1
    count0, count1, count2 = gc.get_count()
    t0, t1, t2 = _thresholds
    if t0 <= 0 or count0 < t0:
        return -1
    generation = (2 if count2 >= t2 else 1) if count1 >= t1 else 0
    while generation >= 0 and slack < SLACK_NEEDED[generation]:
        generation -= 1
    if generation >= 0:
        gc.collect(generation)
    return generation


def holders() -> int:
    """How many holds are in force (for tests)."""
    return _holders
