"""Progress on stderr: silent for short runs, a redrawn line on a terminal, a line every 10 %
otherwise, nothing without a stream. A fake clock drives it (no sleeps, no timed asserts)."""

from __future__ import annotations

import io

from sva.sim.progress import Progress


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_run_shorter_than_the_delay_shows_nothing() -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress("paper-1", 250.0, out, clock=clock, tty=False)
    for done in range(0, 251, 10):
        clock.t += 0.05  # 1.3 s in all: under the 2 s delay
        p.update(float(done))
    p.finish()
    assert out.getvalue() == "" and not p.shown


def test_plain_stream_gets_a_line_per_ten_percent() -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress("healthy-1h", 3600.0, out, clock=clock, tty=False)
    for done in range(0, 3601, 10):  # 361 updates, 0.1 s apart: 36 s of wall
        clock.t += 0.1
        p.update(float(done))
    p.finish()
    lines = out.getvalue().splitlines()
    # the first line comes after the 2 s delay (at 10 %: 200 s simulated by then)
    assert [ln.split(":")[1].split("%")[0].strip() for ln in lines] == [
        str(10 * k) for k in range(1, 11)]
    assert "\r" not in out.getvalue()
    assert lines[4].startswith("healthy-1h:  50 %  1800/3600 s simulated")
    assert "100x real time" in lines[-1] and lines[-1].endswith("ETA 0 s")


def test_terminal_line_is_redrawn_in_place_and_ended() -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress("paper-1", 250.0, out, clock=clock, tty=True)
    for done in range(0, 251, 5):  # 51 updates 0.1 s apart
        clock.t += 0.1
        p.update(float(done))
    p.finish()
    text = out.getvalue()
    draws = text.split("\r")[1:]
    # shown after 2 s, at most every 0.2 s: 2.1 .. 5.1 s, every other update, and the end
    assert 10 <= len(draws) <= 18
    assert all(d.endswith("\x1b[K") for d in draws[:-1])
    assert draws[-1].endswith("\x1b[K\n") and text.count("\n") == 1
    assert "100 %  250/250 s simulated" in draws[-1]
    first = draws[0]
    assert "ETA" in first and "x real time" in first


def test_sweep_progress_counts_runs_and_simulated_hours() -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress("drift", 4, out, unit="runs", clock=clock, tty=False)
    for n in range(1, 5):
        clock.t += 3.0
        p.update(n, 600.0 * n)
    assert out.getvalue().splitlines()[0] == (
        "drift:  25 %  1/4 runs, 0.17 h simulated  200x real time  ETA 9 s")
    assert out.getvalue().splitlines()[-1].startswith("drift: 100 %  4/4 runs, 0.67 h")


def test_no_stream_no_output() -> None:
    clock = Clock()
    p = Progress("x", 10.0, None, clock=clock)
    clock.t += 10.0
    p.update(10.0)
    p.finish()
    assert not p.shown and p.done == 10.0
