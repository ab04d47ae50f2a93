"""``svamaster``: command one SVA actuator node over CANopen (the master side).

    svamaster --bus vcan0 open                   # open, wait for S5 with a progress display
    svamaster goto 45 --bus vcan0                # options before or after the command
    export SVA_BUS=ws://127.0.0.1:54701/         # or name the bus once for every tool
    svamaster status --json
    svamaster monitor --duration 10
    svamaster fault inject --sensor position --kind ZERO_VOLT
    svamaster nmt reset
    svamaster log                                # the stroke log (0x2600), by SDO block upload
    svamaster signature --plot sig.png           # the last stroke's torque vs angle (0x2601)
    svamaster lss scan --first 0x20 --store --bus vcan0   # number the unconfigured nodes
    svamaster boot                               # start the application (0x1F51, SIIS)
    svamaster sdo read 0x1018 2                  # raw SDO, decoded by the EDS (or give TYPE)
    svamaster sdo write 0x1017 0 UNSIGNED16 500
    svamaster scan                               # node-IDs that answer, with their 0x1018
    svamaster nmt start --all                    # NMT broadcast (node-ID 0)
    svamaster dump --duration 10                 # candump, decoded with the EDS's names
    svamaster --bus vcan0 --bus vcan1 line       # two lines: where each node is, its counters
    svamaster --bus vcan0 --bus vcan1 line --use B   # move the nodes to line B (0x07F)

The bus: --bus (or python-can's -i/-c), else $SVA_BUS, else python-can's configuration
(~/.canrc, CAN_INTERFACE/CAN_CHANNEL, ...); with none of them svamaster stops at once (exit 2)
rather than talk to an in-process bus where no node can be.

Actuator commands (``open close esd hold preload reset goto``) are written to 0x2000 by SDO;
unless ``--no-wait`` the tool then waits, on the state received by TPDO, for open -> S5,
close -> S4, esd -> S8, hold -> S6, preload -> S4, reset -> S8 or S4, goto -> S4, S5 or S6,
showing the state and the position from TPDO1 on stderr. ``status``, ``monitor`` and the
actuator commands first put the node OPERATIONAL (PDOs flow only there) unless
``--no-start``. ``--timeout`` bounds the waits of the actuator commands, ``status``,
``monitor`` and ``nmt``; each sub-command offers only the options it acts on. Fault injection
needs a node started with ``--test-mode``.

Exit status: 0 done (also when a reader such as ``head`` closes stdout); 1 error (no
answer from the node, SDO abort, bus error); 2 bad usage or no bus named; 3 refused by the
device (the reason is printed); 4 timed out; 5 the actuator went to another state while
waiting (fault S11, ESD); 130 interrupted while waiting.
"""

from __future__ import annotations

import argparse
import atexit
import gc
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from enum import Enum
from typing import TYPE_CHECKING, TextIO, TypeVar

import can

from sva.bus import BusSpec
from sva.cli.common import (
    DEFAULT_HUB_URL,
    add_bus_arguments,
    add_logging_arguments,
    add_version_argument,
    bus_spec_from_args,
    configure_logging,
    parse_node_id,
    parse_u32,
    pipe_safe,
)
from sva.cli.lines import add_line_parser, open_master_bus, repeatable_bus, run_line
from sva.master import (
    NMT_COMMANDS,
    CommandRefused,
    MasterError,
    ProcessData,
    SdoError,
    Status,
    SvaMaster,
    TestModeRefused,
    Timeout,
    UnexpectedState,
)
from sva.master.errors import is_no_answer
from sva.profile import Command, FaultKind, SensorId, State

if TYPE_CHECKING:  # imported where used: the node's modules cost every command start-up
    from sva.node.signature import Signature

logger = logging.getLogger("sva.svamaster")

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_REFUSED = 3
EXIT_TIMEOUT = 4
EXIT_UNEXPECTED = 5
EXIT_INTERRUPTED = 130

#: How long (s, from when the master starts listening) ``status`` waits for the TPDOs that
#: come on their own within it (TPDO1: 100 ms event timer); it asks for the others at once.
STATUS_PDO_WINDOW = 0.1
S = State
_MOVING_FAILURES = frozenset({S.S11_FAULT, S.S7_ESD, S.S8_SAFE})
#: command word -> (command, states that complete it, states that fail it)
ACTUATOR_COMMANDS: dict[str, tuple[Command, frozenset[State], frozenset[State]]] = {
    "open": (Command.OPEN, frozenset({S.S5_OPEN}), _MOVING_FAILURES),
    "close": (Command.CLOSE, frozenset({S.S4_CLOSED}), _MOVING_FAILURES),
    "esd": (Command.ESD, frozenset({S.S8_SAFE}), frozenset({S.S11_FAULT})),
    "hold": (Command.HOLD, frozenset({S.S6_HOLDING}), _MOVING_FAILURES),
    "preload": (Command.PRELOAD, frozenset({S.S4_CLOSED}), _MOVING_FAILURES),
    "reset": (Command.RESET, frozenset({S.S8_SAFE, S.S4_CLOSED}), frozenset({S.S11_FAULT})),
    "goto": (Command.GOTO, frozenset({S.S4_CLOSED, S.S5_OPEN, S.S6_HOLDING}),
             _MOVING_FAILURES),
}
FAULT_KINDS = [k.name for k in FaultKind if k != FaultKind.NONE]
SENSOR_NAMES = tuple(sensor.key for sensor in SensorId)


def _add_connection_options(parser: argparse.ArgumentParser, *, top: bool) -> None:
    """Bus, node, EDS, SDO timeout and logging: on the main parser with their defaults and
    repeated on every sub-command (SUPPRESS: absent there, the main parser's value stays), so
    that they work before and after the sub-command."""
    def default(value: object) -> object:
        return value if top else argparse.SUPPRESS

    add_bus_arguments(parser)
    parser.add_argument("--node-id", type=parse_node_id, default=default(0x20),
                        help="node-ID of the actuator, 1..127, decimal or 0x.. (default 0x20)")
    parser.add_argument("--eds", metavar="FILE", default=default(None),
                        help="EDS file (default eds/sva.eds)")
    parser.add_argument("--sdo-timeout", type=_positive_float, default=default(1.0),
                        metavar="S", help="SDO response timeout (default 1 s)")
    add_logging_arguments(parser, defaults=top)


#: What ``--timeout`` bounds, per kind of sub-command (the ones not here do not wait).
_TIMEOUT_HELP = {
    "actuator": "seconds to wait for completion (default 60)",
    "data": "seconds to wait for the node to be OPERATIONAL and send its PDOs (default 60, "
            "at most 10 for the start)",
    "nmt": "seconds to wait for the node's heartbeat in the new state, or its boot-up after "
           "a reset (default 60)",
}


def _flow_parser(*, start: bool, wait: bool, timeout: str) -> argparse.ArgumentParser:
    """A parent parser with the waiting options a sub-command really uses."""
    flow = argparse.ArgumentParser(add_help=False)
    if start:
        flow.add_argument("--no-start", action="store_true", default=argparse.SUPPRESS,
                          help="do not put the node OPERATIONAL first")
    if wait:
        flow.add_argument("--no-wait", action="store_true", default=argparse.SUPPRESS,
                          help="do not wait for the command to complete")
    flow.add_argument("--timeout", type=_positive_float, metavar="S", default=argparse.SUPPRESS,
                      help=_TIMEOUT_HELP[timeout])
    return flow


def _json_parser() -> argparse.ArgumentParser:
    as_json = argparse.ArgumentParser(add_help=False)
    as_json.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                         help="print the result as JSON (NDJSON, one object a line, for "
                         "monitor, scan and dump)")
    return as_json


def _emit(args: argparse.Namespace, text: str, result: dict[str, object]) -> None:
    """Print a result: the text, or with --json one JSON object on one line."""
    print(json.dumps(result) if args.json else text, flush=True)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or math.isinf(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _fault_kind(text: str) -> str:
    name = text.strip().upper().replace("-", "_")
    if name not in FAULT_KINDS:
        raise argparse.ArgumentTypeError(
            f"unknown fault kind {text!r} (one of {', '.join(FAULT_KINDS)})")
    return name


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svamaster", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version_argument(parser)
    _add_connection_options(parser, top=True)
    parser.add_argument("--timeout", type=_positive_float, metavar="S", default=60.0,
                        help="default of the sub-command's --timeout (default 60)")
    parser.set_defaults(no_start=False, no_wait=False, json=False)
    common = argparse.ArgumentParser(add_help=False)
    _add_connection_options(common, top=False)
    as_json = _json_parser()
    actuator = [common, _flow_parser(start=True, wait=True, timeout="actuator"), as_json]
    data = [common, _flow_parser(start=True, wait=False, timeout="data"), as_json]

    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    helps = {"open": "open the valve (-> S5)", "close": "close the valve (-> S4)",
             "esd": "emergency shutdown (-> S8)", "hold": "hold the position (-> S6)",
             "preload": "preload the fail-safe spring (S8 -> S4)",
             "reset": "acknowledge a fault (S11 -> S8 or S4)"}
    for word, text in helps.items():
        sub.add_parser(word, parents=actuator, help=text, description=text)
    p = sub.add_parser("goto", parents=actuator, help="move to a position (deg)")
    p.add_argument("degrees", type=float, metavar="DEG", help="target position, deg")
    _add_status_parsers(sub, data)
    p = sub.add_parser("fault", parents=[common, as_json],
                       help="inject or clear a sensor fault (node in --test-mode)")
    fault = p.add_subparsers(dest="fault_action", metavar="ACTION", required=True)
    inject = fault.add_parser("inject", parents=[common, as_json], help="inject a sensor fault")
    inject.add_argument("--sensor", choices=SENSOR_NAMES, required=True)
    inject.add_argument("--kind", type=_fault_kind, required=True,
                        help=f"fault kind: {', '.join(FAULT_KINDS)}")
    inject.add_argument("--value", type=float, default=0.0,
                        help="fault value: stuck value, bias, amplitude... (default 0)")
    clear = fault.add_parser("clear", parents=[common, as_json],
                             help="clear an injected sensor fault")
    clear.add_argument("--sensor", choices=SENSOR_NAMES, required=True)
    p = sub.add_parser("nmt", parents=[common, _flow_parser(start=False, wait=True,
                                                            timeout="nmt"), as_json],
                       help="send an NMT command")
    p.add_argument("nmt_command", choices=list(NMT_COMMANDS), metavar="NMT",
                   help=" | ".join(NMT_COMMANDS))
    p.add_argument("--all", dest="nmt_all", action="store_true",
                   help="broadcast to every node (node-ID 0); does not wait")
    sub.add_parser("log", parents=[common, as_json], help="the stroke log (0x2600), read by "
                   "SDO block upload")
    _add_signature_parser(sub, common, as_json)
    _add_lss_parser(sub, common, as_json)
    _add_boot_parser(sub, common, as_json)
    _add_raw_parsers(sub, common, as_json)
    add_line_parser(sub, common, as_json)  # two CAN lines (sva.cli.lines)
    repeatable_bus(parser)
    repeatable_bus(common)  # the sub-commands share its --bus action
    return parser


def _add_status_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                        data: list[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("status", parents=data, help="show the actuator status (from the PDOs on "
                       "the bus and 2 SDO reads)")
    p.add_argument("--estimates", action="store_true",
                   help="also the twin's parameter estimates with their variances (9 SDO "
                        "reads more)")
    p.add_argument("--check-mapping", action="store_true",
                   help="check the TPDO mapping entry by entry (17 SDO reads) instead of by "
                        "the frames' lengths")
    p.add_argument("--pdo-window", type=_non_negative_float, default=STATUS_PDO_WINDOW,
                   metavar="S", help="wait up to S s for the TPDOs whose event timer is at most "
                   "S, ask for the others by remote request at once (and then for those that "
                   "did not come), read the objects of any that did not answer by SDO (default "
                   f"{STATUS_PDO_WINDOW:g}: TPDO1's 100 ms; 1.1 waits for TPDO2's and "
                   "TPDO3's 1 s)")
    p = sub.add_parser("monitor", parents=data, help="live process data from the PDOs, one "
                       "row per sample of the device")
    p.add_argument("--duration", type=_positive_float, metavar="S",
                   help="stop after S seconds (default: at Ctrl-C)")
    p.add_argument("--count", type=_positive_int, metavar="N", help="stop after N rows")
    p.add_argument("--interval", type=_non_negative_float, default=0.0, metavar="S",
                   help="at most one row per S seconds (default: every sample, 5 a second "
                        "with the EDS's TPDO3)")


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0 or math.isinf(value):
        raise argparse.ArgumentTypeError(f"must be 0 or more and finite, not {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be 1 or more, not {text}")
    return value


# -- output --------------------------------------------------------------------------------
def _num(value: float | None, fmt: str = "7.2f") -> str:
    return "-" * len(format(0.0, fmt)) if value is None else format(value, fmt)


def _src(source: object) -> str:
    name = getattr(source, "name", None)
    return "-" if name is None else str(name).lower()


def _state(state: Enum | None) -> str:
    return "-" if state is None else state.name


class Progress:
    """The progress display on stderr: one line rewritten in place on a terminal, else a
    line when the state changes and at most one per second."""

    def __init__(self, label: str, stream: TextIO) -> None:
        self.label = label
        self.stream = stream
        self.tty = stream.isatty()
        self.start = time.monotonic()
        self._last_print = -math.inf
        self._last_state: State | None = None
        self._dirty = False

    def __call__(self, data: ProcessData) -> None:
        now = time.monotonic()
        changed = data.state != self._last_state
        if not changed and now - self._last_print < (0.1 if self.tty else 1.0):
            return
        self._last_state, self._last_print = data.state, now
        line = (f"{self.label}: {now - self.start:5.1f} s  {_state(data.state):<15} "
                f"position {_num(data.position)} deg ({_src(data.position_source)})")
        if self.tty:
            self.stream.write("\r" + line.ljust(78))
            self._dirty = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self._dirty:
            self.stream.write("\n")
            self.stream.flush()
            self._dirty = False


def format_status(st: Status) -> str:
    def flags(f: object) -> str:
        names = getattr(f, "names", None)
        return "-" if names is None else (",".join(names()) or "ok")

    lines = [
        f"node 0x{st.node_id:02X}  NMT {st.nmt_state}  state {_state(st.state)}  "
        f"last refusal {_state(st.last_refusal)}",
        f"position {_num(st.position)} deg  source {_src(st.position_source)}  "
        f"sensor flags {flags(st.position_flags)}",
        f"torque   {_num(st.torque, '7.1f')} Nm   source {_src(st.torque_source)}  "
        f"sensor flags {flags(st.torque_flags)}",
        f"twin     {_num(st.twin_position)} deg  {_num(st.twin_torque, '7.1f')} Nm  "
        f"({st.twin_via or '-'})",
    ]
    if st.estimates is not None:
        e = st.estimates
        lines.append(
            f"eta open {e.eta_open.value:.3f} (var {e.eta_open.variance:.2g})  "
            f"eta close {e.eta_close.value:.3f} (var {e.eta_close.variance:.2g})  "
            f"Coulomb friction {e.coulomb_friction.value:.1f} Nm "
            f"(var {e.coulomb_friction.variance:.3g})")
    if st.error_register is not None:
        history = " ".join(f"0x{v & 0xFFFF:04X}" for v in st.error_history) or "-"
        lines.append(f"error register 0x{st.error_register:02X}  error history {history}")
    for rec in st.emcy:
        lines.append(f"received {rec}")
    return "\n".join(lines)


# -- commands ------------------------------------------------------------------------------
def _run_actuator_command(master: SvaMaster, args: argparse.Namespace) -> int:
    command, targets, failures = ACTUATOR_COMMANDS[args.command]
    if not args.no_start:
        master.ensure_operational(timeout=min(args.timeout, 10.0))
    target = args.degrees if args.command == "goto" else None
    master.command(command, target)
    if args.no_wait:
        _emit(args, f"{args.command}: accepted", {"command": args.command, "accepted": True})
        return EXIT_OK
    progress = Progress(args.command, sys.stderr)
    try:
        state = master.wait_for(targets, args.timeout, progress, unexpected=failures)
    finally:
        progress.done()
    data = master.process_data
    elapsed = time.monotonic() - progress.start
    _emit(args, f"{args.command}: {state.name} after {elapsed:.1f} s, "
          f"position {_num(data.position).strip()} deg ({_src(data.position_source)})",
          {"command": args.command, "state": state.name, "elapsed_s": round(elapsed, 3),
           "position": data.position, "position_source": _src(data.position_source)})
    return EXIT_OK


def _run_status(master: SvaMaster, args: argparse.Namespace) -> int:
    if not args.no_start:
        # PDOs flow only in OPERATIONAL (entering it sends every TPDO at once); not waited
        # for here: the status waits for the TPDOs itself and reads what did not come
        master.nmt("start")
    if args.check_mapping:
        master.verify_pdo_mapping()
    window = min(args.timeout, args.pdo_window)
    st = master.status(estimates=args.estimates, pdo_window=window)
    if st.pdo_age is None and not args.no_start:  # no TPDO at all: the node is starting
        master.ensure_operational(timeout=min(args.timeout, 10.0))
        st = master.status(estimates=args.estimates, pdo_window=window)
    if args.json:
        print(json.dumps(st.to_dict(), indent=2))
    else:
        print(format_status(st))
    return EXIT_OK


def _run_monitor(master: SvaMaster, args: argparse.Namespace) -> int:
    from sva.master.monitor import MonitorLimits, MonitorView, run_monitor

    view = MonitorView(sys.stdout, as_json=args.json,
                       title=f"svamaster monitor: node 0x{master.node_id:02X} on "
                             f"{_bus_text(args.bus_spec)}")
    run_monitor(master, view, MonitorLimits(args.duration, args.count, args.interval),
                start=not args.no_start)
    return EXIT_OK


#: Sub-commands that decode the TPDOs with the EDS's mapping, checked by the frames (no SDO
#: read of the configuration; see sva.master.pdo.TpdoReceiver.assume_defaults).
_EDS_MAPPING_COMMANDS = frozenset({"status", "monitor"})
#: The notifier's receive timeout (s) for the commands that end within seconds: closing the
#: master waits for the notifier thread's pending receive, which begins just after the last
#: frame the command waited for (50 ms, a third of ``status``, at canopen's usual cycle).
#: ``monitor`` runs for minutes and keeps :data:`MONITOR_NOTIFIER_CYCLE`.
NOTIFIER_CYCLE = 0.005
MONITOR_NOTIFIER_CYCLE = 0.05


def _run_fault(master: SvaMaster, args: argparse.Namespace) -> int:
    if args.fault_action == "inject":
        master.inject_fault(args.sensor, args.kind, args.value)
        _emit(args, f"fault {args.kind} ({args.value:g}) injected on the {args.sensor} sensor",
              {"fault": args.kind, "value": args.value, "sensor": args.sensor})
    else:
        master.clear_fault(args.sensor)
        _emit(args, f"fault cleared on the {args.sensor} sensor",
              {"fault": None, "sensor": args.sensor})
    return EXIT_OK


def _run_nmt(master: SvaMaster, args: argparse.Namespace) -> int:
    master.nmt(args.nmt_command, wait=not args.no_wait, timeout=args.timeout)
    if args.no_wait:
        _emit(args, f"nmt {args.nmt_command}: sent",
              {"nmt": args.nmt_command, "node_id": args.node_id, "sent": True})
    else:
        state = master.nmt_state
        _emit(args, f"nmt {args.nmt_command}: node 0x{args.node_id:02X} {state}",
              {"nmt": args.nmt_command, "node_id": args.node_id, "nmt_state": state})
    return EXIT_OK


def _run_log(master: SvaMaster, args: argparse.Namespace) -> int:
    """Read the stroke log by block upload (it is up to 900 bytes) and print it."""
    from sva.node import strokelog
    from sva.profile import Sva

    read = _block_read(master, args, Sva.STROKE_LOG.index, "log", "a stroke log",
                       strokelog.decode)
    if isinstance(read, int):
        return read
    data, records = read
    if args.json:
        print(json.dumps([r._asdict() for r in records], indent=2))
        return EXIT_OK
    print(f"{len(records)} stroke(s), oldest first ({len(data)} bytes)")
    print("  end s   kind   dur s  target    end  src    eta  torque  state")
    for r in records:
        print(f"{r.t_end_ms / 1000:7.2f}  {r.kind:<5} {r.duration:6.2f} {r.target:7.2f} "
              f"{r.end_position:6.2f}  {_src(_source_or_none(r.feedback_source)):<5} "
              f"{r.eta_estimate:5.3f} {r.peak_torque:7.1f}  {_state(_state_or_none(r.end_state))}")
    return EXIT_OK


#: What a block-read DOMAIN object decodes to.
T = TypeVar("T")


def _block_read(master: SvaMaster, args: argparse.Namespace, index: int, command: str,
                what: str, decode: Callable[[bytes], T]) -> tuple[bytes, T] | int:
    """A DOMAIN object read by SDO block upload and decoded; the exit status when it fails
    (the node's abort, no answer, or bytes that are not ``what``), with the error printed."""
    from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

    try:
        with master.node.sdo[index].open("rb", block_transfer=True) as stream:
            data = stream.read()
        return data, decode(data)
    except SdoAbortedError as exc:
        print(f"svamaster: {command}: the node refused the block upload: {exc}",
              file=sys.stderr)
    except SdoCommunicationError as exc:
        print(f"svamaster: {command}: {_no_answer_message(args.bus_spec, master.node_id, exc)}",
              file=sys.stderr)
    except ValueError as exc:
        print(f"svamaster: {command}: not {what}: {exc}", file=sys.stderr)
    return EXIT_ERROR


def _add_signature_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                          common: argparse.ArgumentParser,
                          as_json: argparse.ArgumentParser) -> None:
    p = sub.add_parser("signature", parents=[common, as_json],
                       help="the valve signature (0x2601): torque against angle over the last "
                            "completed stroke, read by SDO block upload")
    p.add_argument("--plot", metavar="FILE",
                   help="also write a PNG of torque against angle to FILE (needs matplotlib: "
                        "the plot extra)")
    p.add_argument("--every", type=_positive_int, metavar="N",
                   help="the table shows every Nth point (default: about 20 rows)")


#: Rows of the signature table when --every is not given.
SIGNATURE_ROWS = 20


def _run_signature(master: SvaMaster, args: argparse.Namespace) -> int:
    """Read the valve signature by block upload (up to 2064 bytes), print it, plot it."""
    from sva.node import signature as sig
    from sva.profile import Sva

    if args.plot is not None:  # say so before the transfer, not after it
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("svamaster: signature: --plot needs matplotlib, which is not installed: "
                  "pip install 'sva-twin[plot]'", file=sys.stderr)
            return EXIT_USAGE
    read = _block_read(master, args, Sva.VALVE_SIGNATURE.index, "signature",
                       "a valve signature", sig.decode)
    if isinstance(read, int):
        return read
    data, signature = read
    if signature is None:
        print("[]" if args.json else "no valve signature yet: the node has not completed a "
              "stroke since power-on", flush=True)
        if args.plot is not None:
            print(f"svamaster: signature: no stroke to plot; {args.plot} not written",
                  file=sys.stderr)
        return EXIT_OK
    _print_signature(signature, args, len(data))
    return EXIT_OK if args.plot is None else _plot_signature(signature, args.plot)


def _print_signature(signature: Signature, args: argparse.Namespace, size: int) -> None:
    from sva.node import signature as sig

    info = sig.summary(signature)
    if args.json:
        info["points"] = [list(p) for p in signature.points]
        print(json.dumps([info], indent=2))
        return
    peak = ("" if info["peak_torque"] is None else
            f", peak |torque| {info['peak_torque']:.1f} N m at {info['peak_angle']:.1f} deg, "
            f"breakaway {info['breakaway_torque']:.1f} N m")
    print(f"{signature.kind} stroke ended at {signature.t_end_ms / 1000:.2f} s after "
          f"{signature.duration:.2f} s: {len(signature.points)} point(s){peak} ({size} bytes)")
    every = args.every or max(1, math.ceil(len(signature.points) / SIGNATURE_ROWS))
    print("  angle deg  torque N m")
    for p in signature.points[::every]:
        print(f"  {p.angle:9.2f}  {p.torque:10.1f}")


def _plot_signature(signature: Signature, path: str) -> int:
    """A PNG of torque against angle; matplotlib's Figure without pyplot (no GUI backend,
    no global state)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.add_subplot()
    ax.plot([p.angle for p in signature.points], [p.torque for p in signature.points],
            marker=".", linewidth=1.0)
    ax.set_xlabel("angle, deg")
    ax.set_ylabel("torque, N m")
    ax.set_title(f"valve signature: {signature.kind} stroke ending at "
                 f"{signature.t_end_ms / 1000:.2f} s")
    ax.grid(True)
    try:
        fig.savefig(path, format="png", dpi=100)
    except OSError as exc:
        print(f"svamaster: signature: cannot write the plot: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(f"plot written to {path}", file=sys.stderr)
    return EXIT_OK


def _source_or_none(value: int) -> Enum | None:
    from sva.profile import Source

    try:
        return Source(value)
    except ValueError:
        return None


def _state_or_none(value: int) -> Enum | None:
    try:
        return State(value)
    except ValueError:
        return None


_RUNNERS: dict[str, Callable[[SvaMaster, argparse.Namespace], int]] = {
    "log": _run_log,
    "signature": _run_signature,
    **{word: _run_actuator_command for word in ACTUATOR_COMMANDS},
    "status": _run_status,
    "monitor": _run_monitor,
    "fault": _run_fault,
    "nmt": _run_nmt,
}


def _no_bus_message(spec: BusSpec) -> str:
    return (f"error: no CAN bus named, so svamaster would use {spec}, an in-process bus "
            "where no node can answer. Name the bus of the node: --bus hub (svahub at "
            f"{DEFAULT_HUB_URL}), --bus ws://127.0.0.1:PORT/, --bus vcan0; or set "
            "SVA_BUS=SPEC; or python-can's configuration (~/.canrc, ~/can.conf, can.ini on "
            "Windows, CAN_INTERFACE/CAN_CHANNEL)")


# -- lss (CiA 305) -------------------------------------------------------------------------
def _add_lss_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                    common: argparse.ArgumentParser, as_json: argparse.ArgumentParser) -> None:
    text = ("layer setting services (CiA 305): find and number nodes by their identity "
            "(0x1018: vendor, product, revision, serial); see docs/lss.md")
    p = sub.add_parser("lss", parents=[common], help="LSS: scan, set-id, store, identify",
                       description=text)
    p.add_argument("--lss-timeout", type=_positive_float, default=0.5, metavar="S",
                   help="seconds to wait for each LSS answer (default 0.5; Fastscan costs one "
                   "per 1 bit of an address)")
    lss = p.add_subparsers(dest="lss_action", metavar="ACTION", required=True)
    scan = lss.add_parser("scan", parents=[common, as_json], help="Fastscan the unconfigured nodes "
                          "and number them from --first on")
    scan.add_argument("--first", type=parse_node_id, help="first node-ID (default --node-id)")
    scan.add_argument("--count", type=int, help="stop after this many nodes")
    scan.add_argument("--store", action="store_true", help="store each node-ID in the node")
    set_id = lss.add_parser("set-id", parents=[common, as_json],
                            help="give one node (--serial, or --global) a node-ID")
    set_id.add_argument("new_node_id", type=parse_node_id, metavar="NODE_ID")
    set_id.add_argument("--store", action="store_true", help="store it in the node")
    store = lss.add_parser("store", parents=[common, as_json],
                           help="store a node's node-ID and bit timing in the node")
    identify = lss.add_parser("identify", parents=[common, as_json], help="count the nodes within "
                              "identity ranges, and the unconfigured ones")
    for q in (set_id, store):
        q.add_argument("--serial", type=parse_u32, help="the node's serial number (0x1018 sub 4)")
        q.add_argument("--global", dest="all", action="store_true",
                       help="address every LSS node: only with one node on the bus")
    for q in (set_id, store, identify):
        for name in ("vendor", "product", "revision")[:2 if q is identify else 3]:
            q.add_argument(f"--{name}", type=parse_u32, help=f"{name} (default: the EDS's)")
    for name in ("revision", "serial"):
        identify.add_argument(f"--{name}-low", type=parse_u32, default=0, help=f"lowest {name}")
        identify.add_argument(f"--{name}-high", type=parse_u32, default=0xFFFFFFFF,
                              help=f"highest {name}")


def _run_lss(bus: can.BusABC, args: argparse.Namespace, eds: object) -> int:
    from sva.master.lss import LssAddress, LssFailure, LssTool, eds_identity

    vendor, product, revision = eds_identity(str(eds))
    vendor = vendor if getattr(args, "vendor", None) is None else args.vendor
    product = product if getattr(args, "product", None) is None else args.product
    if args.lss_action != "identify" and getattr(args, "revision", None) is not None:
        revision = args.revision
    address: LssAddress | None = None
    if args.lss_action in ("set-id", "store"):
        if (args.serial is None) == (not args.all):
            print("svamaster: lss: give --serial N (one node) or --global", file=sys.stderr)
            return EXIT_USAGE
        if args.serial is not None:
            address = LssAddress(vendor, product, revision, args.serial)
    try:
        with LssTool(bus, response_timeout=args.lss_timeout) as tool:
            if args.lss_action == "scan":
                first = args.node_id if args.first is None else args.first
                found = tool.scan(first, count=args.count, store=args.store, on_found=lambda a, n:
                                  _emit(args, f"found {a} -> node 0x{n:02X}",
                                        {"found": str(a), "node_id": n}))
                _emit(args, f"lss scan: {len(found)} node(s) numbered"
                      f"{' and stored' if args.store and found else ''}",
                      {"numbered": len(found), "stored": bool(args.store and found)})
            elif args.lss_action == "set-id":
                old = tool.set_node_id(address, args.new_node_id, store=args.store)
                was = "unconfigured" if old == 0xFF else f"0x{old:02X}"
                _emit(args, f"lss set-id: node {was} -> 0x{args.new_node_id:02X}"
                      f"{' (stored)' if args.store else ''}",
                      {"old_node_id": None if old == 0xFF else old,
                       "node_id": args.new_node_id, "stored": bool(args.store)})
            elif args.lss_action == "store":
                stored = tool.store(address)
                _emit(args, f"lss store: node 0x{stored:02X} stored its configuration",
                      {"node_id": stored, "stored": True})
            else:
                count = tool.identify(vendor, product, (args.revision_low, args.revision_high),
                                      (args.serial_low, args.serial_high))
                unconfigured = tool.identify_non_configured()
                _emit(args, f"lss identify: {count} node(s) in range, {unconfigured} "
                      "unconfigured", {"in_range": count, "unconfigured": unconfigured})
    except LssFailure as exc:
        print(f"svamaster: lss {args.lss_action}: {exc}", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK


# -- boot: program control (0x1F51, SIIS start-up) ---------------------------------------
def _add_boot_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                     common: argparse.ArgumentParser, as_json: argparse.ArgumentParser) -> None:
    text = ("program control (0x1F51): start the node's application from bootloader mode "
            "(NMT pre-operational first, then wait for its boot-up), or stop or reset it; "
            "reports 0x1F56 (software id) and 0x1F57 (flash status). See docs/siis-startup.md")
    p = sub.add_parser("boot", parents=[common, as_json], help="start (or --stop, --reset) "
                       "the application via 0x1F51", description=text)
    which = p.add_mutually_exclusive_group()
    which.add_argument("--stop", dest="boot_action", action="store_const", const="stop",
                       help="stop the application (back to bootloader mode)")
    which.add_argument("--reset", dest="boot_action", action="store_const", const="reset",
                       help="restart the running application")
    p.set_defaults(boot_action="start")
    p.add_argument("--boot-timeout", type=_positive_float, default=10.0, metavar="S",
                   help="seconds to wait for the boot-up after start or reset (default 10)")


def _run_boot(bus: can.BusABC, args: argparse.Namespace) -> int:
    from sva.master.connection import Connection
    from sva.master.program import program_control

    connection = Connection(bus, args.node_id, args.eds, sdo_timeout=args.sdo_timeout,
                            notifier_cycle=0.05)
    try:
        report = program_control(connection, args.boot_action, timeout=args.boot_timeout)
    except SdoError as exc:
        if exc.code is None:
            raise
        print(f"svamaster: boot {args.boot_action} refused by node 0x{args.node_id:02X}: {exc}",
              file=sys.stderr)
        return EXIT_REFUSED
    _emit(args, report.text(), report.to_dict())
    return EXIT_OK


# -- raw CANopen: sdo, scan, dump, nmt --all ---------------------------------------------
def _number(high: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text, 0)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r} (decimal or 0x..)") \
                from None
        if not 0 <= value <= high:
            raise argparse.ArgumentTypeError(f"must be 0..0x{high:X}, got {text!r}")
        return value
    return parse


def _data_type(text: str) -> int:
    from sva.master.raw import parse_type

    try:
        return parse_type(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_raw_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser],
                     common: argparse.ArgumentParser, as_json: argparse.ArgumentParser) -> None:
    from sva.master.raw import TYPE_NAMES

    types = ", ".join(TYPE_NAMES)
    p = sub.add_parser("sdo", parents=[common], help="read or write any object by SDO",
                       description="SDO upload/download of any object, as cocomm does. TYPE "
                       f"is an EDS type name ({types}; U8, I16, R32... too); without it the "
                       "EDS's type decodes/encodes the value. DOMAIN and OCTET_STRING values "
                       "are hex bytes.")
    sdo = p.add_subparsers(dest="sdo_action", metavar="ACTION", required=True)
    read = sdo.add_parser("read", parents=[common, as_json], help="read IDX SUB [TYPE]")
    write = sdo.add_parser("write", parents=[common, as_json],
                           help="write IDX SUB [TYPE] VALUE")
    for q in (read, write):
        q.add_argument("index", type=_number(0xFFFF), metavar="IDX", help="index, e.g. 0x1018")
        q.add_argument("subindex", type=_number(0xFF), metavar="SUB", help="sub-index")
    read.add_argument("data_type", type=_data_type, nargs="?", metavar="TYPE",
                      help="data type (default: the EDS's)")
    write.add_argument("words", nargs="+", metavar="[TYPE] VALUE",
                       help="data type (default: the EDS's) and the value")
    p = sub.add_parser("scan", parents=[common, as_json],
                       help="which node-IDs answer on the bus, with their identity (0x1018)")
    p.add_argument("--timeout", dest="scan_timeout", type=_positive_float, default=0.5,
                   metavar="S", help="seconds to collect the answers (default 0.5)")
    p = sub.add_parser("dump", parents=[common, as_json],
                       help="print the frames on the bus, decoded with the EDS's names",
                       description="like candump, with the CANopen meaning of each frame: "
                       "NMT, SYNC, EMCY, heartbeat/boot-up, SDO and PDO (of --node-id, with "
                       "the EDS's default mapping) by COB-ID")
    p.add_argument("--duration", type=_positive_float, metavar="S",
                   help="stop after S seconds (default: at Ctrl-C or --count)")
    p.add_argument("--count", type=_number(1 << 31), metavar="N", help="stop after N frames")


def _raw_runner(args: argparse.Namespace
                ) -> Callable[[can.BusABC, argparse.Namespace], int] | None:
    """The runner of a raw command (it needs the bus, not an :class:`SvaMaster`)."""
    if args.command == "nmt" and args.nmt_all:
        return _run_nmt_all
    return {"sdo": _run_sdo, "scan": _run_scan, "dump": _run_dump,
            "boot": _run_boot}.get(args.command)


def _run_sdo(bus: can.BusABC, args: argparse.Namespace) -> int:
    from sva.master.connection import Connection
    from sva.master.raw import RawSdo, parse_type

    data_type = getattr(args, "data_type", None)
    if args.sdo_action == "write":
        if len(args.words) > 2:
            print("svamaster: sdo write: give IDX SUB [TYPE] VALUE", file=sys.stderr)
            return EXIT_USAGE
        if len(args.words) == 2:
            try:
                data_type = parse_type(args.words[0])
            except ValueError as exc:
                print(f"svamaster: sdo write: {exc}", file=sys.stderr)
                return EXIT_USAGE
    connection = Connection(bus, args.node_id, args.eds, sdo_timeout=args.sdo_timeout,
                            notifier_cycle=0.05)
    connection.open()
    try:
        raw = RawSdo(connection)
        if args.sdo_action == "read":
            result = raw.read(args.index, args.subindex, data_type)
        else:
            try:
                result = raw.write(args.index, args.subindex, args.words[-1], data_type)
            except ValueError as exc:
                print(f"svamaster: sdo write: {exc} (nothing written)", file=sys.stderr)
                return EXIT_USAGE
    finally:
        connection.close()
    where = f"0x{result.index:04X}:{result.subindex:02X}"
    label = " ".join(x for x in (where, result.name, result.type_name) if x)
    verb = "=" if args.sdo_action == "read" else "written:"
    _emit(args, f"{label} {verb} {result.value_text()}", result.to_dict())
    return EXIT_OK


def _run_scan(bus: can.BusABC, args: argparse.Namespace) -> int:
    from sva.master.raw import scan

    found = scan(bus, args.scan_timeout, sdo_timeout=args.sdo_timeout)

    def hex32(value: int | None) -> str:
        return "-" if value is None else f"0x{value:08X}"

    for r in found:
        i = r.identity
        _emit(args, f"node 0x{r.node_id:02X}  device type {hex32(r.device_type)}  vendor "
              f"{hex32(i.vendor_id)}  product {hex32(i.product_code)}  revision "
              f"{hex32(i.revision)}  serial {hex32(i.serial_number)}", r.to_dict())
    if not args.json:
        print(f"scan: {len(found)} node(s) answered within {args.scan_timeout:g} s")
    return EXIT_OK


def _run_dump(bus: can.BusABC, args: argparse.Namespace) -> int:
    import canopen

    from sva.master.dump import FrameDecoder

    decoder = FrameDecoder(canopen.import_od(str(args.eds), args.node_id), args.node_id)
    end = math.inf if args.duration is None else time.monotonic() + args.duration
    count = 0
    try:
        while args.count is None or count < args.count:
            left = end - time.monotonic()
            if left <= 0:
                break
            msg = bus.recv(timeout=min(left, 0.5))
            if msg is None:
                continue
            count += 1
            frame = decoder.decode(msg)
            print(json.dumps(frame.to_dict()) if args.json else frame.line(), flush=True)
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def _run_nmt_all(bus: can.BusABC, args: argparse.Namespace) -> int:
    from sva.master.raw import nmt_broadcast

    nmt_broadcast(bus, NMT_COMMANDS[args.nmt_command])
    _emit(args, f"nmt {args.nmt_command}: sent to all nodes",
          {"nmt": args.nmt_command, "node_id": 0, "sent": True})
    return EXIT_OK


def _bus_text(spec: BusSpec) -> str:
    return str(spec) if spec.source == "spec" else f"{spec} (named by {spec.origin})"


def _no_answer_message(spec: BusSpec, node_id: int, detail: object) -> str:
    return (f"error: no answer from node 0x{node_id:02X} on {_bus_text(spec)}: is svanode "
            f"running? right --node-id? node STOPPED? ({detail})")


class _QuietSdoAborts(logging.Filter):
    """Drops canopen's "Transfer aborted by client" ERROR lines: svamaster reports every
    failed transfer itself, once, naming the bus and the node (shown again with -v)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Transfer aborted by client")


def _run(bus: can.BusABC, spec: BusSpec, args: argparse.Namespace) -> int:
    def fail(code: int, message: str) -> int:
        print(f"svamaster: {message}", file=sys.stderr)
        return code

    try:
        if args.command == "lss":  # LSS addresses nodes by identity, not by node-ID
            return _run_lss(bus, args, args.eds)
        if args.command == "line":
            return run_line(bus, args)
        args.bus_spec = spec
        raw = _raw_runner(args)
        if raw is not None:
            return raw(bus, args)
        mapping = "eds" if args.command in _EDS_MAPPING_COMMANDS else "check"
        cycle = MONITOR_NOTIFIER_CYCLE if args.command == "monitor" else NOTIFIER_CYCLE
        with SvaMaster(bus, args.node_id, args.eds, sdo_timeout=args.sdo_timeout,
                       pdo_mapping=mapping, notifier_cycle=cycle) as master:
            return _RUNNERS[args.command](master, args)
    except CommandRefused as exc:
        return fail(EXIT_REFUSED, f"{args.command} refused by node 0x{args.node_id:02X}: "
                                  f"{exc.text} ({exc.reason.name})")
    except TestModeRefused as exc:
        return fail(EXIT_REFUSED, f"refused: {exc}")
    except UnexpectedState as exc:
        return fail(EXIT_UNEXPECTED, f"{args.command} failed: {exc}")
    except Timeout as exc:
        hint = " (is svanode running? right --node-id?)" if args.command == "nmt" else ""
        return fail(EXIT_TIMEOUT, f"{args.command} timed out on {_bus_text(spec)}{hint}: {exc}")
    except SdoError as exc:
        if is_no_answer(exc):
            return fail(EXIT_ERROR, _no_answer_message(spec, args.node_id, exc))
        return fail(EXIT_ERROR, f"error: {exc}")
    except MasterError as exc:
        return fail(EXIT_ERROR, f"error: {exc}")
    except KeyboardInterrupt:
        return fail(EXIT_INTERRUPTED, "interrupted")


def _no_collection_at_exit() -> None:
    """Have the interpreter skip its garbage collection at exit (:func:`gc.freeze` as the
    last ``atexit`` call: the collector then ignores every object that exists).

    That collection walks all the objects of the ~320 modules a command imports (python-can,
    canopen, asyncio, ...) and takes 30-40 ms here, a seventh of ``svamaster status`` as a
    process, to free memory the operating system takes back anyway. Objects are still
    released by their reference counts as the modules are torn down; only cycles are left to
    the end of the process. svamaster shuts its bus down itself (see :func:`main`), so no
    resource waits for a cycle's finaliser. In-process callers (tests) keep their collector
    until their own exit."""
    atexit.unregister(gc.freeze)  # once, however often main() runs in one process
    atexit.register(gc.freeze)


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    _no_collection_at_exit()
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args)
    if not args.verbose:
        logging.getLogger("canopen.sdo.client").addFilter(_QuietSdoAborts())
    try:
        from sva.profile import eds_path  # not sva.node.od: 50 ms of node imports

        args.eds = args.eds or eds_path()
        with open(args.eds):
            pass
    except OSError as exc:
        print(f"svamaster: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    spec = bus_spec_from_args(args, parser)
    if spec.source == "default":
        print(f"svamaster: {_no_bus_message(spec)}", file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = open_master_bus(spec, args)  # --bus twice: both lines, with failover
    except can.CanError as exc:
        text = str(exc)
        if str(spec) not in text or spec.source != "spec":
            text = f"cannot open the CAN bus {_bus_text(spec)}: {text}"
        print(f"svamaster: error: {text}", file=sys.stderr)
        return EXIT_ERROR
    try:
        return _run(bus, spec, args)
    finally:
        bus.shutdown()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
