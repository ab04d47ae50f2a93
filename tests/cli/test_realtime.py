"""``--realtime PRIORITY`` (sva.cli.common.enter_realtime): SCHED_FIFO before any thread.

The policy is never really changed here (the suite may run as root): os.sched_setscheduler
is replaced by a recorder."""

from __future__ import annotations

import errno
import os
import threading
from typing import Any

import can
import pytest

from sva.cli import svanode
from sva.cli.common import enter_realtime

pytestmark = pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO here")


def _recorder(calls: list[Any], error: Exception | None = None) -> Any:
    def setter(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append((pid, policy, param.sched_priority))
        if error is not None:
            raise error
    return setter


def test_enter_realtime_puts_the_calling_thread_under_sched_fifo(
        monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[Any] = []
    monkeypatch.setattr(os, "sched_setscheduler", _recorder(calls))
    enter_realtime(20)
    assert calls == [(0, os.SCHED_FIFO, 20)]


def test_a_refusal_says_what_the_priority_needs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler",
                        _recorder([], PermissionError(errno.EPERM, "Operation not permitted")))
    with pytest.raises(PermissionError) as info:
        enter_realtime(30)
    assert info.value.errno == errno.EPERM
    assert "CAP_SYS_NICE" in str(info.value) and "RLIMIT_RTPRIO of at least 30" in str(
        info.value)


def test_a_system_without_the_call_is_told_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(os, "sched_setscheduler")
    with pytest.raises(OSError) as info:
        enter_realtime(10)
    assert info.value.errno == errno.ENOSYS


@pytest.mark.parametrize("text", ["0", "100", "x", "-1"])
def test_svanode_refuses_what_is_not_a_fifo_priority(
        text: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        svanode.main(["--realtime", text])
    assert info.value.code == 2
    assert "--realtime" in capsys.readouterr().err


def test_svanode_refused_the_priority_stops_before_opening_the_bus(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(os, "sched_setscheduler",
                        _recorder([], PermissionError(errno.EPERM, "Operation not permitted")))

    def no_bus(*_args: object) -> can.BusABC:
        raise AssertionError("the bus was opened after a refused --realtime")

    monkeypatch.setattr(svanode, "_open_bus", no_bus)
    assert svanode.main(["--realtime", "10", "-q"]) == 2
    assert "svanode: error: --realtime 10: not permitted" in capsys.readouterr().err


def test_svanode_enters_the_policy_before_the_bus_starts_its_threads(
        monkeypatch: pytest.MonkeyPatch) -> None:
    order: list[Any] = []
    monkeypatch.setattr(os, "sched_setscheduler", _recorder(order))

    def bus(*_args: object) -> can.BusABC:
        order.append("bus")
        raise can.CanError("no bus in this test")

    monkeypatch.setattr(svanode, "_open_bus", bus)
    assert svanode.main(["--realtime", "15", "-q"]) == 1
    assert order == [(0, os.SCHED_FIFO, 15), "bus"]


def test_another_refusal_names_the_option(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler",
                        _recorder([], OSError(errno.EINVAL, "Invalid argument")))
    with pytest.raises(OSError) as info:
        enter_realtime(5)
    assert info.value.errno == errno.EINVAL
    assert info.value.strerror == "--realtime 5: Invalid argument"


def test_threads_started_before_are_named_in_a_warning(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", _recorder([]))
    stop = threading.Event()
    early = threading.Thread(target=stop.wait, daemon=True)
    early.start()
    try:
        with caplog.at_level("WARNING", logger="sva.cli.common"):
            enter_realtime(5)
    finally:
        stop.set()
        early.join(timeout=5)
    assert any("already running keep the ordinary policy" in r.getMessage()
               for r in caplog.records)
