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

The bus options are python-can's own (:mod:`can.cli`: ``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, ``--fd``, ``--timing``, ``--bus-kwargs``) plus ``--bus SPEC`` (see
:mod:`sva.bus.spec`); with none of them, ``$SVA_BUS``, then python-can's configuration, then
the in-process default.
"""

from __future__ import annotations

import argparse
import errno
import functools
import logging
import os
import sys
import threading
from collections.abc import Sequence
from typing import Any, Protocol

import can
import can.cli

from sva.bus import (
    DEFAULT_BUS_SPEC,
    DEFAULT_HUB_HOST,
    DEFAULT_HUB_PORT,
    BusSpec,
    BusSpecError,
    hub_url,
    resolve_bus_spec,
)

__all__ = [
    "THIRD_PARTY_LOGGERS",
    "add_bus_arguments",
    "add_logging_arguments",
    "add_realtime_argument",
    "add_version_argument",
    "bus_from_args",
    "bus_spec_from_args",
    "configure_logging",
    "enter_realtime",
    "open_bus_spec",
    "parse_node_id",
    "pipe_safe",
    "tool_version",
]

#: Format of log lines on stderr.
LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"
#: Libraries whose loggers stay at WARNING unless -v: canopen logs every SDO transfer it
#: serves at INFO ("Expedited upload for 0x2200:08", hundreds a minute on a node).
THIRD_PARTY_LOGGERS = ("canopen", "can", "can_remote")
DEFAULT_HUB_URL = hub_url(DEFAULT_HUB_HOST, DEFAULT_HUB_PORT)
# python-can CLI options passed to the bus as they are (besides -i/-c/-b, which name the bus).
_PYTHON_CAN_BUS_OPTIONS = ("fd", "data_bitrate", "timing")


def add_bus_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add ``--bus`` and ``--allow-remote-host`` (in a "CAN bus" group, which is returned),
    then python-can's own bus options from :func:`can.cli.add_bus_arguments`
    (``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``, ``--data-bitrate``,
    ``--timing``, ``--bus-kwargs``).

    Every default is ``argparse.SUPPRESS`` (absent options leave no attribute): the same call on
    a main parser and on its sub-command parsers lets the options stand before or after the
    sub-command, the one given last winning.
    """
    group = parser.add_argument_group(
        "CAN bus",
        "Which bus, first match wins: --bus (or python-can's -i/-c); $SVA_BUS (a bus spec); "
        "python-can's configuration (~/.canrc, ~/can.conf, /etc/can.conf, can.ini on "
        f"Windows, CAN_INTERFACE/CAN_CHANNEL, ...); else {DEFAULT_BUS_SPEC} (in-process only).",
    )
    group.add_argument(
        "--bus",
        metavar="SPEC",
        default=argparse.SUPPRESS,
        help="bus spec: a SocketCAN interface (vcan0, can1), virtual[:CHANNEL] (one process "
        "only), a CAN hub ws://127.0.0.1:PORT/ or hub://127.0.0.1:PORT, 'hub' for "
        f"{DEFAULT_HUB_URL} (see svahub), or INTERFACE:CHANNEL for any python-can interface",
    )
    group.add_argument(
        "--allow-remote-host",
        action="store_true",
        default=argparse.SUPPRESS,
        help="allow a CAN hub URL whose host is not a loopback address",
    )
    can.cli.add_bus_arguments(parser, group_title="CAN bus, python-can's options")
    return group


def _bus_options(args: argparse.Namespace) -> dict[str, Any]:
    """The interface options of python-can's CLI (``--fd``, ``--timing``, ``--bus-kwargs``...)
    that were given, as keyword arguments for the bus."""
    options: dict[str, Any] = {}
    for name in _PYTHON_CAN_BUS_OPTIONS:
        if name in args:
            options[name] = getattr(args, name)
    options.update(getattr(args, "bus_kwargs", None) or {})
    return options


def bus_spec_from_args(
    args: argparse.Namespace,
    parser: argparse.ArgumentParser | None = None,
    *,
    config_context: str | None = None,
) -> BusSpec:
    """The :class:`~sva.bus.BusSpec` chosen by the arguments of :func:`add_bus_arguments`
    (``--bus``, then ``-i/-c``, then ``$SVA_BUS``, then python-can's configuration, then the
    default; see :func:`sva.bus.resolve_bus_spec`).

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

    Extra keyword arguments go to the python-can interface (after those of ``--fd``,
    ``--timing``, ``--bus-kwargs`` ...). The caller must shut the bus down.

    :raises BusSpecError: as :func:`bus_spec_from_args` (or ``parser.error()`` with a parser).
    :raises can.CanInitializationError: if the bus cannot be opened.
    """
    spec = bus_spec_from_args(args, parser, config_context=config_context)
    return open_bus_spec(spec, args, receive_own_messages=receive_own_messages, **kwargs)


def open_bus_spec(
    spec: BusSpec,
    args: argparse.Namespace,
    *,
    receive_own_messages: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open ``spec`` (from :func:`bus_spec_from_args`) with the python-can interface options
    in ``args`` and ``kwargs``."""
    options = _bus_options(args)
    options.update(kwargs)
    return spec.open(receive_own_messages=receive_own_messages, **options)


def add_logging_arguments(
    parser: argparse.ArgumentParser, *, defaults: bool = True
) -> argparse._ArgumentGroup:
    """Add ``-v/--verbose`` and ``-q/--quiet`` (both repeatable).

    With ``defaults=False`` they leave no attribute when absent (for sub-command parsers that
    repeat the main parser's options).
    """
    default: object = 0 if defaults else argparse.SUPPRESS
    group = parser.add_argument_group("logging")
    group.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=default,
        help="more log output (repeat for more: -vv is debug); also lets the libraries' "
        "(canopen, python-can) INFO/DEBUG lines through",
    )
    group.add_argument(
        "-q",
        "--quiet",
        action="count",
        default=default,
        help="less log output (repeat for less)",
    )
    return group


def configure_logging(args: argparse.Namespace, *, default_level: int = logging.WARNING) -> int:
    """Set up logging to stderr at ``default_level`` moved by ``-v``/``-q``; return the level.

    Each ``-v`` lowers the threshold by one step (WARNING -> INFO -> DEBUG), each ``-q`` raises
    it (-> ERROR -> CRITICAL). The libraries in :data:`THIRD_PARTY_LOGGERS` stay at WARNING
    (or the tool's level if higher) unless ``-v`` is given.
    """
    verbose = getattr(args, "verbose", 0) or 0
    steps = verbose - (getattr(args, "quiet", 0) or 0)
    level = min(logging.CRITICAL, max(logging.DEBUG, default_level - 10 * steps))
    logging.basicConfig(level=level, format=LOG_FORMAT, force=True)
    for name in THIRD_PARTY_LOGGERS:
        logging.getLogger(name).setLevel(level if verbose > 0 else max(level, logging.WARNING))
    return level


def tool_version(prog: str) -> str:
    """``PROG VERSION (python-can X, canopen Y, Python Z)`` for ``--version``."""
    from importlib import metadata

    import sva

    def version_of(dist: str) -> str:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "not installed"

    python = ".".join(str(part) for part in sys.version_info[:3])
    return (f"{prog} {sva.__version__} (python-can {version_of('python-can')}, "
            f"canopen {version_of('canopen')}, Python {python})")


def add_version_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--version`` (prints :func:`tool_version` and exits 0) and ``--print-completion
    SHELL`` (a completion script generated from the tool's parser: :mod:`sva.cli.completion`),
    the two options every tool has on its main parser."""
    from sva.cli.completion import add_completion_argument

    parser.add_argument("--version", action="version", version=tool_version(parser.prog))
    add_completion_argument(parser)


class ToolMain(Protocol):
    """A tool's ``main(argv=None) -> exit status``."""

    def __call__(self, argv: Sequence[str] | None = None) -> int: ...


def pipe_safe(main: ToolMain) -> ToolMain:
    """Decorate a tool's ``main``: a closed stdout (``svamaster monitor | head``) ends it with
    status 0 and no traceback.

    The tool's own ``finally`` blocks run first (the bus is shut down). stdout is then pointed
    at /dev/null so that the interpreter's last flush at exit cannot fail again.
    """

    @functools.wraps(main)
    def wrapper(argv: Sequence[str] | None = None) -> int:
        try:
            status = main(argv)
            sys.stdout.flush()  # a block-buffered pipe is written here, not at exit
            return status
        except BrokenPipeError:
            pass
        except OSError as exc:
            if exc.errno != errno.EPIPE:
                raise
        _silence_stdout()
        return 0

    return wrapper


def _silence_stdout() -> None:
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # replaced or closed (tests, embedding)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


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


def parse_u32(text: str) -> int:
    """An UNSIGNED32 for argparse ``type=`` (an LSS identity field): any ``int(text, 0)`` form.

    :raises argparse.ArgumentTypeError: naming the bad value.
    """
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= value <= 0xFFFFFFFF:
        raise argparse.ArgumentTypeError(f"must be 0..0xFFFFFFFF, got {text!r}")
    return value


def _fifo_priority(text: str) -> int:
    """A SCHED_FIFO priority (Linux: 1-99)."""
    low, high = 1, 99
    if hasattr(os, "sched_get_priority_min"):
        low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(
            os.SCHED_FIFO)
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{value} is not a SCHED_FIFO priority ({low}-{high})")
    return value


def add_realtime_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--realtime", type=_fifo_priority, metavar="PRIORITY",
        help="run the whole process under SCHED_FIFO at PRIORITY (1-99, Linux; as "
        "'chrt -f PRIORITY'): no ordinary process can hold the control loop off the CPU. "
        "Needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of PRIORITY")


def enter_realtime(priority: int) -> None:
    """Put the calling thread under SCHED_FIFO at ``priority``; on Linux every thread it starts
    afterwards inherits the policy, so call it before the bus and the node start theirs (a
    receive thread left at normal priority holding the GIL would hold the loop up with it).

    Why: on a loaded machine the scheduler hands the CPU to other processes for several ms at
    a time, longer than a period's idle time; a loop that sleeps most of its period loses
    nothing to a real-time policy, the kernel's RT throttling (95 % by default) still bounds it.

    :raises OSError: naming what is missing (no such call here; not permitted)."""
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None:
        raise OSError(errno.ENOSYS, "--realtime needs Linux's sched_setscheduler, which this "
                      "system does not have")
    log = logging.getLogger(__name__)
    if threading.active_count() > 1:  # started before: they keep the ordinary policy
        log.warning("--realtime: %d thread(s) already running keep the ordinary policy",
                    threading.active_count() - 1)
    try:
        setter(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        raise PermissionError(
            errno.EPERM, f"--realtime {priority}: not permitted ({exc.strerror}); it needs "
            "root, CAP_SYS_NICE (docker run --cap-add SYS_NICE) or an RLIMIT_RTPRIO of at "
            f"least {priority} (ulimit -r), and a cgroup with real-time runtime where the "
            "kernel schedules real-time by group") from None
    except OSError as exc:
        raise OSError(exc.errno, f"--realtime {priority}: {exc.strerror}") from None
    log.info("real-time: SCHED_FIFO priority %d", priority)
