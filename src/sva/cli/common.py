"""Argument helpers shared by the sva command line tools (svasim, svanode, svamaster, svahub).

::

    parser = argparse.ArgumentParser(prog="svanode")
    add_bus_arguments(parser)
    add_logging_arguments(parser)
    parser.add_argument("--node-id", type=parse_node_id, default=0x20)
    args = parser.parse_args(argv)
    configure_logging(args)
    with bus_from_args(args, parser) as bus:
        ...

The bus options follow python-can's own tools (``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, falling back to python-can's configuration), plus ``--bus SPEC`` (see
:mod:`sva.bus.spec`).
"""

from __future__ import annotations

import argparse
import logging
from typing import Any

import can

from sva.bus import DEFAULT_BITRATE, DEFAULT_BUS_SPEC, BusSpec, BusSpecError, resolve_bus_spec

__all__ = [
    "add_bus_arguments",
    "add_logging_arguments",
    "bus_from_args",
    "bus_spec_from_args",
    "configure_logging",
    "parse_node_id",
]

#: Format of log lines on stderr.
LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def add_bus_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add ``--bus``, ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate`` and
    ``--allow-remote-host`` (in a "CAN bus" group, which is returned)."""
    group = parser.add_argument_group(
        "CAN bus",
        "Choose the bus with --bus, or python-can style with -i/-c; with neither, python-can's "
        f"configuration (~/.canrc, CAN_INTERFACE, ...) is used, else {DEFAULT_BUS_SPEC}.",
    )
    group.add_argument(
        "--bus",
        metavar="SPEC",
        help="bus spec: a SocketCAN interface (vcan0, can1), virtual[:CHANNEL] (one process "
        "only), a CAN hub ws://127.0.0.1:PORT/ or hub://127.0.0.1:PORT (see svahub), "
        "or INTERFACE:CHANNEL for any python-can interface",
    )
    group.add_argument(
        "-i",
        "--interface",
        choices=sorted(can.VALID_INTERFACES),
        metavar="INTERFACE",
        help="python-can interface (socketcan, virtual, remote, pcan, ...)",
    )
    group.add_argument(
        "-c",
        "--channel",
        help="channel of the interface (vcan0, a hub URL, ...); alone, it is read as a bus "
        "spec unless python-can's configuration names an interface",
    )
    group.add_argument(
        "-b",
        "--bitrate",
        type=_positive_int,
        metavar="BIT/S",
        help=f"bit rate where the interface takes one (default {DEFAULT_BITRATE}; SocketCAN's "
        "is set with ip link, virtual buses have none)",
    )
    group.add_argument(
        "--allow-remote-host",
        action="store_true",
        help="allow a CAN hub URL whose host is not a loopback address",
    )
    return group


def bus_spec_from_args(
    args: argparse.Namespace,
    parser: argparse.ArgumentParser | None = None,
    *,
    config_context: str | None = None,
) -> BusSpec:
    """The :class:`~sva.bus.BusSpec` chosen by the arguments of :func:`add_bus_arguments`.

    :raises BusSpecError: if the options are bad; with ``parser``, ``parser.error()`` is
        called instead (exit status 2 with a usage message).
    """
    try:
        return resolve_bus_spec(
            getattr(args, "bus", None),
            interface=getattr(args, "interface", None),
            channel=getattr(args, "channel", None),
            bitrate=getattr(args, "bitrate", None),
            config_context=config_context,
            allow_remote_host=getattr(args, "allow_remote_host", False),
        )
    except BusSpecError as exc:
        if parser is None:
            raise
        parser.error(str(exc))


def bus_from_args(
    args: argparse.Namespace,
    parser: argparse.ArgumentParser | None = None,
    *,
    config_context: str | None = None,
    receive_own_messages: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open the bus chosen by the arguments of :func:`add_bus_arguments`.

    Extra keyword arguments go to the python-can interface. The caller must shut the bus down.

    :raises BusSpecError: as :func:`bus_spec_from_args` (or ``parser.error()`` with a parser).
    :raises can.CanInitializationError: if the bus cannot be opened.
    """
    spec = bus_spec_from_args(args, parser, config_context=config_context)
    return spec.open(receive_own_messages=receive_own_messages, **kwargs)


def add_logging_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add ``-v/--verbose`` and ``-q/--quiet`` (both repeatable)."""
    group = parser.add_argument_group("logging")
    group.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="more log output (repeat for more: -vv is debug)",
    )
    group.add_argument(
        "-q",
        "--quiet",
        action="count",
        default=0,
        help="less log output (repeat for less)",
    )
    return group


def configure_logging(args: argparse.Namespace, *, default_level: int = logging.WARNING) -> int:
    """Set up logging to stderr at ``default_level`` moved by ``-v``/``-q``; return the level.

    Each ``-v`` lowers the threshold by one step (WARNING -> INFO -> DEBUG), each ``-q`` raises
    it (-> ERROR -> CRITICAL).
    """
    steps = getattr(args, "verbose", 0) - getattr(args, "quiet", 0)
    level = min(logging.CRITICAL, max(logging.DEBUG, default_level - 10 * steps))
    logging.basicConfig(level=level, format=LOG_FORMAT, force=True)
    return level


def parse_node_id(text: str) -> int:
    """A CANopen node id for argparse ``type=``: decimal (``32``) or hex (``0x20``), 1..127.

    :raises argparse.ArgumentTypeError: naming the bad value.
    """
    cleaned = text.strip()
    try:
        is_hex = cleaned[:2].lower() == "0x"
        value = int(cleaned[2:], 16) if is_hex else int(cleaned, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"invalid node id {text!r}: give a number 1..127, decimal (32) or hex (0x20)"
        ) from None
    if not 1 <= value <= 127:
        raise argparse.ArgumentTypeError(
            f"node id {text!r} out of range: must be 1..127 (0x01..0x7F)"
        )
    return value
