"""svahub: run a loopback CAN hub in the foreground.

Processes on this machine share one CAN bus through it, without SocketCAN::

    $ svahub
    ws://127.0.0.1:54701/
    $ svanode --bus ws://127.0.0.1:54701/ &      # or --bus hub://127.0.0.1:54701, --bus hub
    $ svamaster --bus ws://127.0.0.1:54701/

The first line on stdout is the URL clients connect to (useful with ``--port 0``). The hub
stops cleanly, with exit status 0, on Ctrl-C (SIGINT) or SIGTERM. POSIX only (it
waits for those signals with :func:`signal.sigwait`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Sequence

from sva.bus import DEFAULT_HUB_CHANNEL, DEFAULT_HUB_HOST, DEFAULT_HUB_PORT, Hub, HubError
from sva.cli.common import add_logging_arguments, configure_logging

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
    add_logging_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args, default_level=logging.INFO)
    try:
        hub = Hub(args.host, args.port, args.channel)
    except ValueError as exc:
        parser.error(str(exc))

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
        try:
            signum = signal.sigwait(_STOP_SIGNALS)
            logger.info("got %s, stopping", signal.Signals(signum).name)
        finally:
            hub.stop()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    return 0


if __name__ == "__main__":
    sys.exit(main())
