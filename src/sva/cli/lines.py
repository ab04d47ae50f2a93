"""``--bus`` given twice: two CAN lines (A, the default line, then B, the redundant one).

The shared ``--bus`` option (:func:`sva.cli.common.add_bus_arguments`) keeps the last value;
:func:`repeatable_bus` makes it also collect every value in ``args.bus_lines``, so that
``svanode --bus vcan0 --bus vcan1`` (or two hub URLs, or two virtual channels) names line A
and line B. Any bus spec works for either line: one bus per line, the way SocketCAN has one
interface per line. A third ``--bus`` is a usage error.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import can
import canopen

from sva.bus import BusSpec
from sva.cli.common import bus_from_args, open_bus_spec
from sva.master.connection import MasterLines, resend_on_other_line
from sva.profile import Line, Obj, Sva

__all__ = ["add_line_parser", "bus_lines", "open_lines", "open_master_bus", "repeatable_bus",
           "run_line"]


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


# -- svamaster: two lines, and the ``line`` sub-command -------------------------------------------
#: Sub-objects of 0x6012 that ``svamaster line`` shows, in order.
COUNTERS: tuple[tuple[str, Obj], ...] = (
    ("a_tx_errors", Sva.LINE_A_TX_ERRORS), ("a_rx_errors", Sva.LINE_A_RX_ERRORS),
    ("a_bus_off", Sva.LINE_A_BUS_OFF), ("b_tx_errors", Sva.LINE_B_TX_ERRORS),
    ("b_rx_errors", Sva.LINE_B_RX_ERRORS), ("b_bus_off", Sva.LINE_B_BUS_OFF),
    ("active_line", Sva.ACTIVE_LINE), ("line_switches", Sva.LINE_SWITCHES),
)
#: How long ``svamaster line`` listens for heartbeats on both lines by default (seconds).
DEFAULT_LISTEN = 1.5


def open_master_bus(spec: BusSpec, args: argparse.Namespace) -> can.BusABC:
    """svamaster's bus: ``spec`` (the first --bus), or both lines as :class:`MasterLines`."""
    if len(bus_lines(args)) < 2:
        return open_bus_spec(spec, args)
    return open_lines(args, None, lambda buses: MasterLines(buses))


def add_line_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                    common: argparse.ArgumentParser, as_json: argparse.ArgumentParser) -> None:
    text = ("two CAN lines (--bus twice): which line each node is active on, its 0x6012 "
            "counters; --use A|B moves the nodes to a line (0x07F on it)")
    p = sub.add_parser("line", parents=[common, as_json], help=text, description=text)
    p.add_argument("--use", choices=("A", "B", "both"), type=str.upper, default=None,
                   help="A or B: send 'indicate active interface' (0x07F) on that line, and "
                   "send on it; both: no indication, each node keeps its line, the master "
                   "sends on line A and fails over to B (default: only show)")
    p.add_argument("--listen", type=float, default=DEFAULT_LISTEN, metavar="S",
                   help=f"seconds to listen for heartbeats on both lines (default "
                   f"{DEFAULT_LISTEN:g})")


def _counters(network: canopen.Network, node_id: int, eds: str, timeout: float
              ) -> dict[str, int] | str:
    """0x6012 of one node by SDO (on the master's current line, with failover), or why not."""
    node = canopen.RemoteNode(node_id, canopen.import_od(eds, node_id))
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = timeout
    resend_on_other_line(node, network.bus)
    try:
        return {name: int.from_bytes(node.sdo.upload(obj.index, obj.subindex), "little")
                for name, obj in COUNTERS}
    except canopen.SdoAbortedError as exc:
        return f"no 0x6012 ({exc})"
    except canopen.SdoCommunicationError as exc:
        return f"no SDO answer ({exc})"
    finally:
        network.nodes.pop(node_id, None)


def run_line(bus: can.BusABC, args: argparse.Namespace) -> int:
    """``svamaster line``: 0 done, 2 without two lines or with a bad --listen."""
    if not isinstance(bus, MasterLines):
        print("svamaster: line needs two lines: --bus LINE_A --bus LINE_B", file=sys.stderr)
        return 2
    if not 0 < args.listen <= 60:
        print(f"svamaster: --listen must be in (0, 60] s, not {args.listen:g}", file=sys.stderr)
        return 2
    if args.use in ("A", "B"):
        bus.use(Line[args.use])
    start = time.monotonic()
    network = canopen.Network(bus)
    network.connect()
    try:
        threading.Event().wait(args.listen)  # collecting heartbeats for a while, on purpose
        heard = bus.heard(since=start)
        nodes = sorted(set(heard) | {args.node_id})
        report = {node_id: _counters(network, node_id, str(args.eds), args.sdo_timeout)
                  for node_id in nodes}
    finally:
        if network.notifier is not None:
            network.notifier.stop(1.0)
        network.bus = None  # the bus is the caller's
    result = {"master_line": bus.current.name, "failovers": bus.failovers,
              "nodes": [{"node_id": n, "heartbeat_lines": sorted(x.name for x in heard.get(n, ())),
                         **(c if isinstance(c, dict) else {"error": c})}
                        for n, c in report.items()]}
    print(json.dumps(result) if getattr(args, "json", False) else _line_text(result), flush=True)
    return 0


def _line_text(result: dict[str, Any]) -> str:
    lines = [f"master on line {result['master_line']} ({result['failovers']} failovers)",
             "node  heartbeat  active  A tx/rx/bus-off    B tx/rx/bus-off    switches"]
    for n in result["nodes"]:
        hb = "+".join(n["heartbeat_lines"]) or "-"
        if "error" in n:
            lines.append(f"0x{n['node_id']:02X}  {hb:9}  {n['error']}")
            continue
        active = Line(n["active_line"]).name if n["active_line"] in (0, 1) else "?"
        a = f"{n['a_tx_errors']}/{n['a_rx_errors']}/{n['a_bus_off']}"
        b = f"{n['b_tx_errors']}/{n['b_rx_errors']}/{n['b_bus_off']}"
        lines.append(f"0x{n['node_id']:02X}  {hb:9}  {active:6}  {a:17}  {b:17}  "
                     f"{n['line_switches']}")
    return "\n".join(lines)
