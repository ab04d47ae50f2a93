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
"""

from __future__ import annotations

import gc
import logging
import threading
import time

logger = logging.getLogger(__name__)

_lock = threading.Lock()
_holders = 0


def hold() -> None:
    """Collect now, then freeze the heap (until every :func:`hold` is :func:`release`\\ d)."""
    global _holders
    with _lock:
        t0 = time.perf_counter()
        found = gc.collect()
        gc.freeze()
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


def holders() -> int:
    """How many holds are in force (for tests)."""
    return _holders
