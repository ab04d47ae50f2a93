"""svahub: run a loopback CAN hub in the foreground.

Processes on this machine share one CAN bus through it, without SocketCAN::

    $ svahub
    ws://127.0.0.1:54701/
    $ svanode --bus ws://127.0.0.1:54701/ &      # or --bus hub://127.0.0.1:54701, --bus hub
    $ svamaster --bus ws://127.0.0.1:54701/

With ``--bitrate 50000`` the hub is a CAN line with wire time (sva.bus.wiretime): each frame
takes its bit-stuffed time on a line of that rate, the lowest identifier wins when the line
goes idle, each client has a transmit buffer of ``--tx-queue`` frames per CAN identifier (a
frame that does not fit is dropped); ``--stats-interval S`` logs the bus load, frames/s,
latencies and drops every S seconds, and ``GET /stats`` on the hub's port answers them as JSON.

The first line on stdout is the URL clients connect to (useful with ``--port 0``). The hub
stops cleanly, with exit status 0, on Ctrl-C (SIGINT) or SIGTERM. POSIX only (it
waits for those signals with :func:`signal.sigwait`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence

from sva.bus import (
    DEFAULT_HUB_CHANNEL,
    DEFAULT_HUB_HOST,
    DEFAULT_HUB_PORT,
    Hub,
    HubError,
    HubLimits,
)
from sva.bus.wiretime import DEFAULT_QUEUE_LIMIT, Line
from sva.cli.common import add_logging_arguments, add_version_argument, configure_logging

logger = logging.getLogger(__name__)

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="svahub",
        description="Run a CAN hub on the loopback interface: a shared CAN bus for several "
        "processes on a machine without SocketCAN. Clients connect with "
        "--bus ws://HOST:PORT/ (python-can-remote protocol). Prints the URL, then serves "
        "until Ctrl-C or SIGTERM.",
    )
    parser.add_argument(
        "--host",
        default=DEFAULT_HUB_HOST,
        help=f"loopback address to listen on (default {DEFAULT_HUB_HOST}; 127.0.0.0/8, ::1 "
        "or localhost only)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_HUB_PORT,
        help=f"TCP port (default {DEFAULT_HUB_PORT}; 0 picks a free one, see the printed URL)",
    )
    parser.add_argument(
        "--channel",
        default=DEFAULT_HUB_CHANNEL,
        help=f"name of the hub's bus, shown to clients (default {DEFAULT_HUB_CHANNEL})",
    )
    _add_limit_arguments(parser)
    _add_fault_arguments(parser)
    _add_line_arguments(parser)
    add_logging_arguments(parser)
    add_version_argument(parser)
    return parser


def _add_fault_arguments(parser: argparse.ArgumentParser) -> None:
    """For tests and demos of two CAN lines (one hub per line): fail this hub's line."""
    group = parser.add_argument_group("line failure (tests; docs/line-redundancy.md)")
    group.add_argument("--fail-after", type=float, metavar="S", default=None,
                       help="fail the line S seconds after the start (see --fail-mode)")
    group.add_argument("--fail-mode", choices=("drop", "corrupt", "jam"), default="drop",
                       help="drop: nothing is delivered; corrupt: frames arrive as error "
                       "frames; jam: a flood of CAN-ID 0x001 (default drop)")


def _add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = HubLimits()
    group = parser.add_argument_group(
        "limits",
        "Bounds on what one client can make the hub do (a client over them is cut "
        "off or its request refused; the other clients go on).",
    )
    group.add_argument(
        "--max-message",
        type=int,
        metavar="BYTES",
        default=defaults.max_message,
        help=f"largest WebSocket message accepted (default {defaults.max_message}; at least 1024)",
    )
    group.add_argument(
        "--queue-size",
        type=int,
        metavar="FRAMES",
        default=defaults.queue_size,
        help=f"frames queued for one client; a client that falls this far behind is "
        f"disconnected (default {defaults.queue_size})",
    )
    group.add_argument(
        "--max-periodic",
        type=int,
        metavar="N",
        default=defaults.max_periodic,
        help=f"periodic tasks one client may run on the hub (default {defaults.max_periodic})",
    )
    group.add_argument(
        "--min-period",
        type=float,
        metavar="SECONDS",
        default=defaults.min_period,
        help=f"shortest period of a periodic task (default {defaults.min_period:g} s)",
    )
    group.add_argument(
        "--max-clients",
        type=int,
        metavar="N",
        default=defaults.max_clients,
        help=f"clients served at once (default {defaults.max_clients})",
    )
    group.add_argument(
        "--send-buffer",
        type=int,
        metavar="BYTES",
        default=defaults.send_buffer,
        help=f"kernel send buffer per client socket (default {defaults.send_buffer})",
    )


def _add_line_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "wire time", "Model a CAN line: frame times at a bit rate, arbitration by identifier, "
        "transmit queues, bus load and latency statistics.")
    group.add_argument("--bitrate", type=int, metavar="BIT/S",
                       help="relay frames at the pace of a CAN line of this bit rate, e.g. "
                       "50000 (default: no wire time, frames are relayed at once)")
    group.add_argument("--tx-queue", type=int, metavar="FRAMES", default=DEFAULT_QUEUE_LIMIT,
                       help="with --bitrate: frames one client may have waiting for the line "
                       "per CAN identifier; "
                       f"more are dropped and counted (default {DEFAULT_QUEUE_LIMIT})")
    group.add_argument("--stats-interval", type=float, metavar="SECONDS",
                       help="log the hub's (and the line's) statistics every SECONDS")


def _line(args: argparse.Namespace) -> Line | None:
    if args.stats_interval is not None and not args.stats_interval > 0:
        raise ValueError("--stats-interval must be > 0")
    if args.bitrate is None:
        return None
    return Line(args.bitrate, queue_limit=args.tx_queue)


def _wait_for_stop(hub: Hub, interval: float | None) -> int:
    """The stop signal's number; meanwhile, every ``interval`` s, a statistics log line."""
    if interval is None:
        return signal.sigwait(_STOP_SIGNALS)
    while True:
        info = signal.sigtimedwait(_STOP_SIGNALS, interval)
        if info is not None:
            return info.si_signo
        line = hub.line_stats()
        st = hub.stats
        logger.info("hub: %d client(s), %d frames in, %d slow clients dropped%s",
                    hub.client_count, st.frames_in, st.slow_clients_dropped,
                    f"; {line.line()}" if line is not None else "")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args, default_level=logging.INFO)
    try:
        limits = HubLimits(
            max_message=args.max_message,
            queue_size=args.queue_size,
            max_periodic=args.max_periodic,
            min_period=args.min_period,
            max_clients=args.max_clients,
            send_buffer=args.send_buffer,
        )
        hub = Hub(args.host, args.port, args.channel, limits=limits, line=_line(args))
    except ValueError as exc:
        parser.error(str(exc))
    if args.fail_after is not None and not 0 <= args.fail_after < 1e6:
        parser.error(f"--fail-after must be 0 or more seconds, not {args.fail_after:g}")

    # Block the stop signals in every thread (the hub's threads inherit the mask) and take
    # them with sigwait() in this one: a handler could run late, as a signal is delivered to
    # any thread that does not block it, while this thread sleeps in a lock.
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        try:
            url = hub.start()
        except HubError as exc:
            print(f"svahub: error: {exc}", file=sys.stderr)
            return 1
        print(url, flush=True)
        fault = None
        if args.fail_after is not None:  # a timer thread: it inherits the blocked signals
            fault = threading.Timer(args.fail_after, hub.fail_line, (args.fail_mode,))
            fault.daemon = True
            fault.start()
        try:
            signum = _wait_for_stop(hub, args.stats_interval)
            logger.info("got %s, stopping", signal.Signals(signum).name)
        finally:
            if fault is not None:
                fault.cancel()
            hub.stop()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    return 0


if __name__ == "__main__":
    sys.exit(main())
