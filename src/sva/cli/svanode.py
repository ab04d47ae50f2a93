"""``svanode``: one simulated subsea valve actuator on a CAN bus (SIIS Level 2 CANopen).

    svanode --bus vcan0 --node-id 0x20
    svanode --bus ws://127.0.0.1:54701/ --test-mode     # several processes through svahub
    svanode --bus virtual --speed 10 --duration 60      # in-process, 10x faster than real time
    svanode --bus vcan0 --bus vcan1 --node-id 0x20      # two CAN lines: A default, B redundant
    svanode --bus ws://127.0.0.1:54701/ --node-id 0x20-0x2B   # 12 nodes in one process
    svanode --bus ws://127.0.0.1:54701/ --field examples/field-tree.yaml

With a node-ID range or a field file (docs/field.md) one process runs several complete nodes
(each its own firmware, world, object dictionary, parameter and LSS files) on one bus, with
one receive path and one loop thread; node i gets serial number --serial + i unless the field
file gives one; --params and --lss-store then take a directory (or 'none').

Parameters saved with 0x1010 go to --params FILE, by default node-0xNN.json (per node-ID) in
$SVA_STATE_DIR, else $XDG_STATE_HOME/sva, else ~/.local/state/sva; with --params none a save is
refused (0x08000020) rather than acknowledged and lost at the next start.

Without --node-id the node takes the node-ID its LSS store keeps (CiA 305 store configuration:
--lss-store FILE, by default lss-sn-SSSSSSSS.json, the --serial number in hex, in the same
directory); with none stored it comes up unconfigured and waits for a node-ID by LSS (it sends
nothing and answers LSS only). Its parameters then go to node-sn-SSSSSSSS.json, which does not
depend on the node-ID. An explicit --node-id wins over a stored one. See docs/lss.md.

The object dictionary is imported from the EDS at start-up; the actuator loop runs at the
control period of the configuration (100 Hz by default).  Ctrl-C or SIGTERM stops it cleanly
(loop, heartbeat and EMCY stop, bus shut down) with exit status 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import can

from sva.cli.common import (
    add_bus_arguments,
    add_logging_arguments,
    add_realtime_argument,
    add_version_argument,
    configure_logging,
    enter_realtime,
    parse_node_id,
    parse_u32,
)
from sva.cli.lines import open_lines, repeatable_bus
from sva.config.schema import ActuatorConfig
from sva.node import heap
from sva.node.app import ActuatorNode
from sva.node.errors import NodeError
from sva.node.field import NodeSet
from sva.node.lines import NodeLines
from sva.node.lss import LssStore, default_lss_file, default_serial_parameter_file
from sva.node.storage import default_parameter_file
from sva.profile.lss import UNCONFIGURED
from sva.world import World

if TYPE_CHECKING:
    from sva.config.field import FieldNode, FieldSpec

logger = logging.getLogger("sva.svanode")
#: The EDS's serial number (0x1018 sub 4), svanode's default --serial.
EDS_SERIAL_NUMBER = 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svanode", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version_argument(parser)
    add_bus_arguments(parser)
    repeatable_bus(parser)  # --bus twice: two CAN lines (sva.node.lines)
    parser.add_argument("--node-id", type=_parse_node_ids, default=None,
                        help="CANopen node-ID, 1..127, decimal or 0x.. (default: the one the LSS "
                        "store keeps, else unconfigured, waiting for LSS); FIRST-LAST (e.g. "
                        "0x20-0x2B) runs one node per ID in this process")
    _add_field_arguments(parser)
    _add_lss_arguments(parser)
    parser.add_argument("--config", metavar="FILE", help="actuator configuration YAML")
    parser.add_argument("--eds", metavar="FILE", help="EDS file (default eds/sva.eds)")
    add_realtime_argument(parser)
    parser.add_argument("--speed", type=float, default=1.0,
                        help="simulated seconds per wall-clock second (default 1 = real time)")
    parser.add_argument("--duration", type=float, help="stop after this many wall seconds")
    parser.add_argument("--test-mode", action="store_true",
                        help="allow fault injection from the bus (object 0x2101)")
    parser.add_argument("--params", "--parameter-file", dest="params", metavar="FILE|none",
                        help="JSON file keeping the parameters saved with 0x1010 (default: "
                        "node-0xNN.json in $SVA_STATE_DIR, else $XDG_STATE_HOME/sva, else "
                        "~/.local/state/sva); 'none': no file, a save is refused (0x08000020)")
    parser.add_argument("--start-off", action="store_true",
                        help="start unpowered (S1) with the spring released, instead of closed "
                        "and preloaded (S4)")
    _add_autostart_arguments(parser)
    _add_reconnect_argument(parser)
    add_logging_arguments(parser)
    return parser


def _add_autostart_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--autostart", dest="autostart", action="store_const", const=True,
                       default=None, help="start the application at power-up (the default, "
                       "unless the configuration says 'autostart: false')")
    group.add_argument("--no-autostart", "--siis", dest="autostart", action="store_const",
                       const=False, help="SIIS power-up: bootloader mode, no heartbeat, the "
                       "application waits for a master's start in 0x1F51 (svamaster boot); "
                       "see docs/siis-startup.md")


def parameter_file(args: argparse.Namespace) -> Path | None:
    """The parameter file of ``--params``: the per-node default (per serial number without
    ``--node-id``), a path, or None ('none')."""
    if args.params is None:
        if args.node_id is None:
            return default_serial_parameter_file(args.serial)
        return default_parameter_file(args.node_id)
    if args.params.lower() == "none":
        return None
    return Path(args.params)


# -- LSS (CiA 305) -------------------------------------------------------------------------------
def _add_lss_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--serial", type=parse_u32, default=EDS_SERIAL_NUMBER,
                        metavar="N", help="serial number, 0x1018 sub 4, the node's LSS address "
                        "with the EDS identity; nodes on one bus need distinct ones (default "
                        f"{EDS_SERIAL_NUMBER})")
    parser.add_argument("--lss-store", metavar="FILE|none",
                        help="file keeping the LSS store configuration (node-ID, bit timing; "
                        "default: lss-sn-SSSSSSSS.json beside the parameter files); 'none': "
                        "LSS store configuration is refused")


def lss_store(args: argparse.Namespace) -> LssStore | None:
    """The LSS store of ``--lss-store``: the per-serial-number default, a path, or None."""
    if args.lss_store is None:
        return LssStore(default_lss_file(args.serial))
    if args.lss_store.lower() == "none":
        return None
    return LssStore(args.lss_store)


def start_node_id(args: argparse.Namespace, store: LssStore | None) -> int:
    """``--node-id``, else the stored LSS node-ID, else 0xFF (unconfigured)."""
    stored = store.load() if store is not None else None
    if args.node_id is not None:
        if stored is not None and stored.node_id != args.node_id:
            logger.warning("--node-id 0x%02X wins over the node-ID 0x%02X stored in %s",
                           args.node_id, stored.node_id, store.path if store else "")
        return int(args.node_id)
    return stored.node_id if stored is not None else UNCONFIGURED


def _add_reconnect_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reconnect-timeout", type=float, metavar="SECONDS",
                        help="on a CAN hub bus: when the hub goes away, reconnect (with backoff) "
                        "for up to SECONDS, then exit with status 1 (default: keep trying)")


def _open_bus(args: argparse.Namespace, parser: argparse.ArgumentParser,
              stop: threading.Event) -> can.BusABC:
    """The bus; a hub bus reconnects when the hub goes away, and giving up (after
    --reconnect-timeout) stops svanode, as a signal would."""
    if args.reconnect_timeout is not None and not args.reconnect_timeout >= 0:
        parser.error("--reconnect-timeout must be >= 0")
    bus = open_lines(args, parser, NodeLines, reconnect=True,
                     reconnect_timeout=args.reconnect_timeout)
    for line in getattr(bus, "lines", (bus,)):  # two lines: either one giving up stops too
        gave_up = getattr(line, "gave_up", None)
        if isinstance(gave_up, threading.Event):
            def _watch_bus(gave_up: threading.Event = gave_up) -> None:
                gave_up.wait()
                stop.set()

            threading.Thread(target=_watch_bus, name="sva-watch-bus", daemon=True).start()
    return bus


def _stop_on_signals(stop: threading.Event) -> dict[int, Any]:
    """SIGINT and SIGTERM set ``stop``; the handlers they had, to restore."""
    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        logger.info("signal %d: stopping", signum)
        stop.set()

    return {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
def _base_config(path: str | None) -> ActuatorConfig:
    """``--config FILE``, else the defaults. The YAML loader (yaml, sva.config.loader,
    sva.sim.scenario: about 25 ms of a lone node's start) is imported only for a file."""
    if not path:
        return ActuatorConfig()
    from sva.sim.scenario import load_config

    return load_config(path)


def _lone_config(args: argparse.Namespace) -> ActuatorConfig:
    """The lone node's configuration: the file's, with ``--start-off`` applied."""
    config = _base_config(args.config)
    if args.start_off:
        config = dataclasses.replace(config, start_preloaded=False)
    return config


def _autostart(args: argparse.Namespace, config: ActuatorConfig) -> bool:
    """``--autostart`` / ``--no-autostart``, else the configuration's ``autostart``."""
    return bool(config.autostart if args.autostart is None else args.autostart)


def _mode(node: ActuatorNode) -> str:
    return "" if node.device.program.started else "bootloader mode (start: 0x1F51), "


def _print_started(node: ActuatorNode, bus: can.BusABC, args: argparse.Namespace,
                   params: Path | None) -> None:
    node_id = node.node_id
    name = "unconfigured (LSS)" if node_id == UNCONFIGURED else f"0x{node_id:02X}"
    print(f"svanode: node {name} on {bus.channel_info}, {_mode(node)}serial "
          f"0x{args.serial:08X}, loop {1 / node.firmware.dt:.0f} Hz x{args.speed:g}, "
          f"parameters {params if params is not None else 'not saved (--params none)'}",
          flush=True)


def _bus_gave_up(bus: can.BusABC) -> bool:
    return any(isinstance(gave_up := getattr(line, "gave_up", None), threading.Event)
               and gave_up.is_set() for line in getattr(bus, "lines", (bus,)))


def _realtime(args: argparse.Namespace) -> bool:
    """``--realtime``, before any thread starts (they inherit the policy); False: refused."""
    if args.realtime is not None:
        try:
            enter_realtime(args.realtime)
        except OSError as exc:
            print(f"svanode: error: {exc.strerror}", file=sys.stderr)
            return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    from sva.node.od import default_eds_path

    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args, default_level=logging.INFO)
    if not args.speed > 0:
        parser.error("--speed must be > 0")
    if not _realtime(args):
        return 2
    if _is_node_set(args):
        return run_node_set(args, parser)
    try:
        config = _lone_config(args)
        eds = args.eds or default_eds_path()
    except (ValueError, FileNotFoundError) as exc:  # sva.config.loader.ConfigError is one
        print(f"svanode: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    try:
        bus = _open_bus(args, parser, stop)
    except can.CanError as exc:  # names the bus and, where it can, what to do
        print(f"svanode: error: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        print(f"svanode: error: cannot open the bus: {exc}", file=sys.stderr)
        return 1
    old = _stop_on_signals(stop)
    node: ActuatorNode | None = None
    status = 0
    held = False
    try:
        # The simulated world is the node's I/O: it outlives firmware resets (NMT reset node).
        world = World(config)
        params = parameter_file(args)
        store = lss_store(args)
        node_id = start_node_id(args, store)
        node = ActuatorNode(bus, node_id, eds, config, io=world, speed=args.speed,
                            test_mode=args.test_mode, parameter_file=params,
                            serial_number=args.serial, lss_store=store,
                            autostart=_autostart(args, config),
                            receive_filters=True)  # the bus is the node's own
        node.start()
        # As a NodeSet does (sva.node.heap): the start-up garbage collected now, the heap of
        # about 90 000 objects frozen, so no full collection stalls the loop (~25 ms each).
        heap.hold()
        held = True
        _print_started(node, bus, args, params)
        failed = node.failed

        def _watch() -> None:  # a dead loop ends svanode (non-zero), as a signal would
            failed.wait()
            stop.set()

        threading.Thread(target=_watch, name="sva-watch", daemon=True).start()
        stop.wait(args.duration)
        if node.failed.is_set():
            print(f"svanode: error: the actuator loop failed: {node.error!r}", file=sys.stderr)
            status = 1
        elif _bus_gave_up(bus):
            print(f"svanode: error: lost the CAN hub and gave up reconnecting after "
                  f"{args.reconnect_timeout:g} s", file=sys.stderr)
            status = 1
        node.stop()
        st = node.stats
        print(f"svanode: stopped after {st.steps} steps, {st.overruns} overruns, "
              f"max step {st.max_step_us} us, simulated {world.t:.1f} s", flush=True)
    except (NodeError, ValueError, OSError, can.CanError) as exc:
        print(f"svanode: error: {exc}", file=sys.stderr)
        status = 1 if node is not None else 2
    finally:
        if node is not None:
            node.stop()
        if held:
            heap.release()
        bus.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return status


# -- many nodes in one process (sva.node.field) ----------------------------------------------
class NodeRange(tuple[int, int]):
    """``--node-id FIRST-LAST``."""

    __slots__ = ()


def _parse_node_ids(text: str) -> int | NodeRange:
    """A node-ID (see :func:`parse_node_id`) or a range ``FIRST-LAST`` of them."""
    if "-" not in text.strip():
        return parse_node_id(text)
    first_text, _, last_text = text.strip().partition("-")
    first, last = parse_node_id(first_text), parse_node_id(last_text)
    if first > last:
        raise argparse.ArgumentTypeError(
            f"node-ID range {text!r}: the first ID must not be above the last")
    return NodeRange((first, last))


def _add_field_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--field", metavar="FILE",
                        help="field file (YAML, docs/field.md): the nodes this process runs, "
                        "each with its node-ID, valve tag, configuration and faults")


def _is_node_set(args: argparse.Namespace) -> bool:
    return args.field is not None or isinstance(args.node_id, NodeRange)


def _field_spec(args: argparse.Namespace, parser: argparse.ArgumentParser) -> FieldSpec:
    if args.field is not None and args.node_id is not None:
        parser.error("give --field or --node-id, not both (the field file names the nodes)")
    from sva.config.field import load_field, node_range

    base = _base_config(args.config)
    if args.field is not None:
        spec = load_field(args.field, base)
    else:
        first, last = args.node_id
        spec = node_range(first, last, base)
    if args.start_off:
        spec = dataclasses.replace(spec, nodes=tuple(
            dataclasses.replace(n, start_off=True) for n in spec.nodes))
    return spec


def _state_dir(value: str | None, parser: argparse.ArgumentParser, option: str) -> Path | None:
    """``--params`` / ``--lss-store`` of a node set: None (the per-node defaults), a
    directory, or 'none' (returned as the empty path)."""
    if value is None:
        return None
    if value.lower() == "none":
        return Path()
    path = Path(value)
    if path.exists() and not path.is_dir():
        parser.error(f"{option} of several nodes is a directory (one file per node) or "
                     f"'none', and {value} is a file")
    return path


def _set_member(field: NodeSet, args: argparse.Namespace, fn: FieldNode, serial: int,
                eds: str, dirs: tuple[Path | None, Path | None]) -> ActuatorNode:
    """One node of the set, with its own world, parameter file and LSS store."""
    params_dir, lss_dir = dirs
    cfg = dataclasses.replace(fn.actuator, start_preloaded=False) if fn.start_off \
        else fn.actuator
    world = World(cfg)
    for fault in fn.faults:
        world.inject_fault(fault.sensor, fault.kind, fault.value)
    name = f"node-0x{fn.node_id:02X}.json"
    params = (default_parameter_file(fn.node_id) if params_dir is None
              else None if params_dir == Path() else params_dir / name)
    lss_name = default_lss_file(serial).name
    store = (LssStore(default_lss_file(serial)) if lss_dir is None
             else None if lss_dir == Path() else LssStore(lss_dir / lss_name))
    return ActuatorNode(field.port(), fn.node_id, eds, cfg, io=world, speed=args.speed,
                        test_mode=args.test_mode, parameter_file=params,
                        serial_number=serial, lss_store=store, use_notifier=False,
                        autostart=_autostart(args, cfg))


def run_node_set(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """svanode with a node-ID range or a field file: a :class:`NodeSet` on one bus."""
    from sva.node.od import default_eds_path

    try:
        spec = _field_spec(args, parser)
        eds = str(args.eds or default_eds_path())
    except (FileNotFoundError, ValueError) as exc:  # a ConfigError is a ValueError
        print(f"svanode: error: {exc}", file=sys.stderr)
        return 2
    dirs = (_state_dir(args.params, parser, "--params"),
            _state_dir(args.lss_store, parser, "--lss-store"))
    stop = threading.Event()
    try:
        bus = _open_bus(args, parser, stop)
    except (can.CanError, OSError, ValueError) as exc:
        print(f"svanode: error: cannot open the bus: {exc}", file=sys.stderr)
        return 1
    old = _stop_on_signals(stop)
    field = NodeSet(bus, receive_filters=True)  # the bus is the set's own
    status = 0
    try:
        for i, fn in enumerate(spec.nodes):
            serial = fn.serial if fn.serial is not None else (args.serial + i) & 0xFFFFFFFF
            field.add(_set_member(field, args, fn, serial, eds, dirs))
        field.start()
        _print_set_started(field, spec, bus, args)
        def _watch() -> None:  # every node's loop failed: svanode ends (non-zero)
            field.failed.wait()
            stop.set()

        threading.Thread(target=_watch, name="sva-watch", daemon=True).start()
        stop.wait(args.duration)
        field.stop()
        status = _report_set_stopped(field, spec, bus, args)
    except (NodeError, ValueError, OSError, can.CanError) as exc:
        print(f"svanode: error: {exc}", file=sys.stderr)
        status = 1 if field.running else 2
    finally:
        field.stop()
        bus.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return status


def _print_set_started(field: NodeSet, spec: FieldSpec, bus: can.BusABC,
                       args: argparse.Namespace) -> None:
    ids = [n.node_id for n in spec.nodes]
    tags = ", ".join(n.tag for n in spec.nodes if n.tag)
    first = field.nodes[0]
    print(f"svanode: {len(field)} nodes 0x{min(ids):02X}..0x{max(ids):02X}"
          f"{f' ({tags})' if tags else ''}{f' field {spec.name!r}' if spec.name else ''} "
          f"on {bus.channel_info}, one loop {1 / first.firmware.dt:.0f} Hz "
          f"x{args.speed:g}", flush=True)


def _report_set_stopped(field: NodeSet, spec: FieldSpec, bus: can.BusABC,
                        args: argparse.Namespace) -> int:
    summary = field.summary()
    worst = summary["worst"]
    print(f"svanode: stopped {summary['nodes']} nodes after {worst['steps']} steps, worst "
          f"node 0x{worst['node_id']:02X}: {worst['overruns']} overruns, max step "
          f"{max(r['max_step_us'] for r in summary['per_node'])} us", flush=True)
    failed = [n for n in field if n.failed.is_set()]
    for node in failed:
        print(f"svanode: error: node 0x{node.node_id:02X}: the actuator loop failed: "
              f"{node.error!r}", file=sys.stderr)
    if _bus_gave_up(bus):
        print(f"svanode: error: lost the CAN hub and gave up reconnecting after "
              f"{args.reconnect_timeout:g} s", file=sys.stderr)
        return 1
    return 1 if failed else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
