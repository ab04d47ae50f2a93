"""``--bus`` given twice: two CAN lines (A, the default line, then B, the redundant one).

The shared ``--bus`` option (:func:`sva.cli.common.add_bus_arguments`) keeps the last value;
:func:`repeatable_bus` makes it also collect every value in ``args.bus_lines``, so that
``svanode --bus vcan0 --bus vcan1`` (or two hub URLs, or two virtual channels) names line A
and line B. Any bus spec works for either line: one bus per line, the way SocketCAN has one
interface per line. A third ``--bus`` is a usage error.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any

import can

from sva.cli.common import bus_from_args

__all__ = ["bus_lines", "open_lines", "repeatable_bus"]


class _BusLines(argparse.Action):
    """``--bus`` as before (the last one wins for one-line code), and each one collected."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: str | Sequence[Any] | None, option_string: str | None = None) -> None:
        lines = [*(getattr(namespace, "bus_lines", None) or ()), str(values)]
        if len(lines) > 2:
            parser.error("--bus at most twice: line A (default) and line B (redundant)")
        namespace.bus_lines = lines
        namespace.bus = lines[0]  # the default line, where one-line code looks


def repeatable_bus(parser: argparse.ArgumentParser) -> None:
    """Let ``--bus`` (added by ``add_bus_arguments``) be given twice on ``parser``."""
    for action in parser._actions:  # argparse has no public way to change an action
        if action.dest == "bus" and "--bus" in action.option_strings:
            action.__class__ = _BusLines
            action.help = (action.help or "") + "; twice: line A (default) and line B " \
                "(redundant) of a two-line network, see docs/line-redundancy.md"
            return
    raise ValueError("the parser has no --bus option")


def bus_lines(args: argparse.Namespace) -> list[str]:
    """The ``--bus`` values given (0, 1 or 2)."""
    return list(getattr(args, "bus_lines", None) or ())


def open_lines(args: argparse.Namespace, parser: argparse.ArgumentParser | None,
               wrap: Callable[[list[can.BusABC]], can.BusABC], **kwargs: Any) -> can.BusABC:
    """Open the bus of each ``--bus`` and, for two, ``wrap`` them into one two-line bus.

    With one (or no) ``--bus`` it is :func:`~sva.cli.common.bus_from_args`. A line that does
    not open closes the one opened before it.
    """
    specs = bus_lines(args)
    if len(specs) < 2:
        return bus_from_args(args, parser, **kwargs)
    opened: list[can.BusABC] = []
    try:
        for spec in specs:
            opened.append(bus_from_args(argparse.Namespace(**{**vars(args), "bus": spec}),
                                        parser, **kwargs))
        return wrap(opened)
    except BaseException:
        for bus in opened:
            bus.shutdown()
        raise
