"""scripts/_benchutil.py, the benchmarks' shared helper: every child it stops has ended when
``stop`` returns (asked, or killed when it does not end in time), and the environment of a
child on an installed ``sva`` has no PYTHONPATH."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "_benchutil.py"


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("_benchutil", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench = _load()

#: Ends when its stdin closes, then writes ``sys.argv[1]`` bytes (more than a pipe holds: it
#: ends only if they are read).
UNTIL_EOF = "import sys; sys.stdin.read(); sys.stdout.write('x' * int(sys.argv[1]))"
#: Says so once SIGTERM is ignored, then waits for signals: only a kill ends it.
IGNORES_TERM = ("import signal; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('ready', flush=True)\nwhile True: signal.pause()")
#: Waits for signals: SIGTERM ends it.
PAUSES = "import signal\nwhile True: signal.pause()"


def _child(code: str, *args: str, stdin: int = subprocess.PIPE) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code, *args], stdin=stdin,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def test_children_asked_by_closing_stdin_end_by_themselves() -> None:
    with contextlib.ExitStack() as stack:  # each Popen's exit closes its pipes
        procs = [stack.enter_context(_child(UNTIL_EOF, "10")) for _ in range(3)]
        bench.stop(procs, 60, bench.close_stdin, drain=True)
    assert [p.returncode for p in procs] == [0, 0, 0]
    assert all(p.stdin is None for p in procs)  # closed, and let go


def test_terminate_ends_a_child_that_does_not_read_stdin() -> None:
    with _child(PAUSES, stdin=subprocess.DEVNULL) as proc:
        bench.stop([proc], 60, bench.terminate, drain=False)
    assert proc.returncode == -signal.SIGTERM


def test_a_child_that_ignores_the_request_is_killed() -> None:
    with _child(IGNORES_TERM, stdin=subprocess.DEVNULL) as proc:
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"  # ignored now
        bench.stop([proc], 0.5, bench.terminate, drain=False)
    assert proc.returncode == -signal.SIGKILL


@pytest.mark.parametrize(("drain", "returncode"), [(True, 0), (False, -signal.SIGKILL)])
def test_drain_reads_what_a_stopping_child_still_writes(drain: bool, returncode: int) -> None:
    # 1 MiB is far more than a pipe buffer: unread, the child blocks in its write until killed
    with _child(UNTIL_EOF, str(1 << 20)) as proc:
        bench.stop([proc], 60 if drain else 1.0, bench.close_stdin, drain=drain)
    assert proc.returncode == returncode


def test_installed_env_drops_pythonpath_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", "/somewhere/src")
    monkeypatch.setenv("SVA_BENCH_PROBE", "kept")
    env = bench.installed_env()
    assert "PYTHONPATH" not in env and env["SVA_BENCH_PROBE"] == "kept"
    assert os.environ["PYTHONPATH"] == "/somewhere/src"  # a copy: this process keeps its own
