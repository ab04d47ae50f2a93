"""What several benchmark scripts share (not a benchmark itself): stopping their child
processes, and the environment of a child that runs an installed ``sva``.

A sibling module: a script run as ``python scripts/bench_x.py`` has scripts/ as sys.path[0],
so ``import _benchutil`` finds it; a test that loads a script from its path puts scripts/ on
sys.path first.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from collections.abc import Callable, Iterable
from typing import Any

#: A child process of a benchmark (text or bytes pipes alike).
Proc = subprocess.Popen[Any]


def terminate(proc: Proc) -> None:
    """Ask a child to stop by SIGTERM (Popen sends nothing to one that has already ended)."""
    proc.terminate()


def close_stdin(proc: Proc) -> None:
    """Ask a child that reads its stdin to the end to stop: close it. A pipe the child has
    already closed (it ended) is as good: the OSError of that close is not the news. The pipe
    is gone afterwards (``proc.stdin`` None): Python 3.11's ``communicate()`` would flush the
    closed file (ValueError)."""
    if proc.stdin is not None:
        with contextlib.suppress(OSError):
            proc.stdin.close()
        proc.stdin = None


def stop(procs: Iterable[Proc], timeout: float, *asks: Callable[[Proc], None],
         drain: bool) -> None:
    """Stop ``procs``: each of ``asks`` in turn to every process (all are asked before any is
    waited for, so they wind down together), then wait for each up to ``timeout`` seconds;
    one still running then is killed and reaped, so none outlives the benchmark.

    ``drain``: wait with ``communicate()``, reading what the child still writes to its pipes
    (a child blocked on a full pipe would not end); ``False`` where another thread of the
    benchmark reads those pipes (two readers of one pipe would split its lines)."""
    procs = list(procs)
    for ask in asks:
        for proc in procs:
            ask(proc)
    for proc in procs:
        try:
            _reap(proc, timeout, drain)
        except subprocess.TimeoutExpired:
            proc.kill()
            _reap(proc, None, drain)


def _reap(proc: Proc, timeout: float | None, drain: bool) -> None:
    if drain:
        proc.communicate(timeout=timeout)
    else:
        proc.wait(timeout)


def installed_env() -> dict[str, str]:
    """This process's environment for a child whose interpreter runs the ``sva`` installed for
    it: without PYTHONPATH (an inherited ``PYTHONPATH=src`` would shadow that package)."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return env
