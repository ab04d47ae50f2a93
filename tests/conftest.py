"""Fixtures every test folder may use."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from cli.toolproc import HubProcess, tool_env


@pytest.fixture
def restored_logging() -> Iterator[None]:
    """The tool's configure_logging (basicConfig(force=True)) replaces the root logger's
    handlers and level: put pytest's back afterwards."""
    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    try:
        yield
    finally:
        for handler in list(root.handlers):
            if handler not in handlers:
                root.removeHandler(handler)
        for handler in handlers:
            if handler not in root.handlers:
                root.addHandler(handler)
        root.setLevel(level)


@pytest.fixture
def svahub_process(tmp_path: Path) -> Iterator[Callable[..., HubProcess]]:
    """``svahub_process(*args)``: ``python -m sva.cli.svahub ARGS`` as a child process
    (:class:`~cli.toolproc.HubProcess`), in the tools' test environment; every one started
    is killed if it still runs, and its pipes closed, after the test."""
    started: list[HubProcess] = []

    def start(*args: str) -> HubProcess:
        hub = HubProcess(*args, env=tool_env(tmp_path))
        started.append(hub)
        return hub

    try:
        yield start
    finally:
        for hub in reversed(started):
            hub.close()
