"""Fixtures for the bus tests: isolated python-can configuration, hubs and buses that are
always shut down."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from sva.bus import Hub, open_bus

RECV_TIMEOUT = 5.0


@pytest.fixture
def isolated_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No python-can configuration from the machine: empty can.rc, no CAN_* variables, and
    config files read only from the returned path (absent until a test writes it)."""
    import os

    monkeypatch.setattr(can, "rc", {})
    for key in list(os.environ):
        if key.startswith("CAN_"):
            monkeypatch.delenv(key)
    config_file = tmp_path / "canrc"
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(config_file)])
    return config_file


@pytest.fixture
def hub() -> Iterator[Hub]:
    """A started hub on 127.0.0.1, ephemeral port; stopped after the test."""
    with Hub(port=0, channel="test-hub") as running:
        yield running


@pytest.fixture
def open_client() -> Iterator[Callable[..., can.BusABC]]:
    """``open_client(spec, **kwargs)``: open_bus() whose buses are shut down after the test."""
    buses: list[can.BusABC] = []

    def _open(spec: str, **kwargs: object) -> can.BusABC:
        bus = open_bus(spec, **kwargs)  # type: ignore[arg-type]
        buses.append(bus)
        return bus

    yield _open
    for bus in buses:
        bus.shutdown()


def recv_exactly(bus: can.BusABC, count: int, timeout: float = RECV_TIMEOUT) -> list[can.Message]:
    """Receive ``count`` messages within ``timeout`` seconds (fails the test otherwise)."""
    deadline = time.monotonic() + timeout
    got: list[can.Message] = []
    while len(got) < count:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        msg = bus.recv(left)
        if msg is not None:
            got.append(msg)
    assert len(got) == count, f"received {len(got)} of {count} messages within {timeout} s"
    return got


def drain(bus: can.BusABC) -> list[can.Message]:
    """Every frame already waiting on ``bus``, without waiting for more."""
    out = []
    while (msg := bus.recv(0)) is not None:
        out.append(msg)
    return out


def assert_nothing_more(bus: can.BusABC, wait: float = 0.2) -> None:
    """No further message arrives within ``wait`` seconds."""
    extra = bus.recv(wait)
    assert extra is None, f"unexpected extra message {extra}"


def frame(arbitration_id: int, data: bytes | list[int] = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
