"""``svanode``: one simulated subsea valve actuator on a CAN bus (SIIS Level 2 CANopen).

    svanode --bus vcan0 --node-id 0x20
    svanode --bus ws://127.0.0.1:54701/ --test-mode     # several processes through svahub
    svanode --bus virtual --speed 10 --duration 60      # in-process, 10x faster than real time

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
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

import can

from sva.cli.common import (
    add_bus_arguments,
    add_logging_arguments,
    add_version_argument,
    bus_from_args,
    configure_logging,
    parse_node_id,
    parse_u32,
)
from sva.config.loader import ConfigError
from sva.config.schema import ActuatorConfig
from sva.node.app import ActuatorNode
from sva.node.errors import NodeError
from sva.node.lss import LssStore, default_lss_file, default_serial_parameter_file
from sva.node.storage import default_parameter_file
from sva.profile.lss import UNCONFIGURED
from sva.sim.scenario import load_config
from sva.world import World

logger = logging.getLogger("sva.svanode")
#: The EDS's serial number (0x1018 sub 4), svanode's default --serial.
EDS_SERIAL_NUMBER = 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svanode", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version_argument(parser)
    add_bus_arguments(parser)
    parser.add_argument("--node-id", type=parse_node_id, default=None,
                        help="CANopen node-ID, 1..127, decimal or 0x.. (default: the one the LSS "
                        "store keeps, else unconfigured, waiting for LSS)")
    _add_lss_arguments(parser)
    parser.add_argument("--config", metavar="FILE", help="actuator configuration YAML")
    parser.add_argument("--eds", metavar="FILE", help="EDS file (default eds/sva.eds)")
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
    _add_reconnect_argument(parser)
    add_logging_arguments(parser)
    return parser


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
    bus = bus_from_args(args, parser, reconnect=True, reconnect_timeout=args.reconnect_timeout)
    gave_up = getattr(bus, "gave_up", None)
    if isinstance(gave_up, threading.Event):
        def _watch_bus() -> None:
            gave_up.wait()
            stop.set()

        threading.Thread(target=_watch_bus, name="sva-watch-bus", daemon=True).start()
    return bus


def _bus_gave_up(bus: can.BusABC) -> bool:
    gave_up = getattr(bus, "gave_up", None)
    return isinstance(gave_up, threading.Event) and gave_up.is_set()


def main(argv: Sequence[str] | None = None) -> int:
    from sva.node.od import default_eds_path

    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args, default_level=logging.INFO)
    if not args.speed > 0:
        parser.error("--speed must be > 0")
    try:
        config = load_config(args.config) if args.config else ActuatorConfig()
        eds = args.eds or default_eds_path()
    except (ConfigError, FileNotFoundError) as exc:
        print(f"svanode: error: {exc}", file=sys.stderr)
        return 2
    if args.start_off:
        import dataclasses

        config = dataclasses.replace(config, start_preloaded=False)
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        logger.info("signal %d: stopping", signum)
        stop.set()

    try:
        bus = _open_bus(args, parser, stop)
    except can.CanError as exc:  # names the bus and, where it can, what to do
        print(f"svanode: error: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        print(f"svanode: error: cannot open the bus: {exc}", file=sys.stderr)
        return 1
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node: ActuatorNode | None = None
    status = 0
    try:
        # The simulated world is the node's I/O: it outlives firmware resets (NMT reset node).
        world = World(config)
        params = parameter_file(args)
        store = lss_store(args)
        node_id = start_node_id(args, store)
        node = ActuatorNode(bus, node_id, eds, config, io=world, speed=args.speed,
                            test_mode=args.test_mode, parameter_file=params,
                            serial_number=args.serial, lss_store=store,
                            receive_filters=True)  # the bus is the node's own
        node.start()
        name = "unconfigured (LSS)" if node_id == UNCONFIGURED else f"0x{node_id:02X}"
        print(f"svanode: node {name} on {bus.channel_info}, serial 0x{args.serial:08X}, "
              f"loop {1 / node.firmware.dt:.0f} Hz x{args.speed:g}, "
              f"parameters {params if params is not None else 'not saved (--params none)'}",
              flush=True)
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
        bus.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
