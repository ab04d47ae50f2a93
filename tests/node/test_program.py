"""Program control (0x1F51/0x1F56/0x1F57) and the SIIS bootloader mode of the device."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator

import can
import pytest

import sva
from sva.node.program import START_DELAY, software_identification
from sva.profile import NmtState, State
from sva.profile.program import FlashError, ProgramStatus, flash_error, flash_status

from .conftest import EDS, NODE_ID, Rig, make_rig

HB = 0x700 + NODE_ID
PROGRAM = (0x1F51, 1)


@pytest.fixture
def boot_rig(bus_factory: Callable[[], can.BusABC]) -> Iterator[Rig]:
    """A device that powered up in bootloader mode (autostart off)."""
    yield from make_rig(bus_factory, autostart=False)


def program_status(rig: Rig) -> int:
    return rig.upload(*PROGRAM)[0]


def write_program(rig: Rig, value: int) -> int | None:
    return rig.download(*PROGRAM, bytes([value]))


def start_application(rig: Rig) -> None:
    """Write start, run the timers past the reset delay, see the fresh boot-up."""
    before = len(rig.log.data(HB))
    assert write_program(rig, 1) is None
    rig.tick(START_DELAY)
    frames = rig.log.wait_count(HB, before + 1)
    assert frames[before] == b"\x00"  # the application's boot-up


def test_bootloader_mode_sends_boot_up_but_no_heartbeat(boot_rig: Rig) -> None:
    assert boot_rig.log.data(HB) == [b"\x00"]  # the bootloader's boot-up (our choice)
    assert boot_rig.device.nmt_state == NmtState.PRE_OPERATIONAL
    for _ in range(5):
        boot_rig.tick(1.0)  # 0x1017 is 1000 ms: five heartbeats if the application ran
    assert program_status(boot_rig) == ProgramStatus.STOPPED  # SDO is served (a barrier too)
    assert boot_rig.log.data(HB) == [b"\x00"]
    assert not boot_rig.device.program.started


def test_start_resets_into_the_application_with_a_fresh_boot_up(boot_rig: Rig) -> None:
    assert write_program(boot_rig, 1) is None
    boot_rig.tick(START_DELAY / 2)
    assert program_status(boot_rig) == ProgramStatus.STOPPED  # not yet: the delay runs
    assert boot_rig.log.data(HB) == [b"\x00"]
    boot_rig.tick(START_DELAY / 2)
    assert boot_rig.log.wait_count(HB, 2) == [b"\x00", b"\x00"]
    assert program_status(boot_rig) == ProgramStatus.STARTED
    boot_rig.tick(1.0)
    assert boot_rig.log.wait_count(HB, 3)[2] == b"\x7f"  # heartbeat on, PRE-OPERATIONAL
    assert write_program(boot_rig, 1) is None  # started already: nothing happens
    boot_rig.tick(START_DELAY)
    assert program_status(boot_rig) == ProgramStatus.STARTED
    assert boot_rig.log.data(HB).count(b"\x00") == 2


def test_writes_only_in_pre_operational(boot_rig: Rig) -> None:
    boot_rig.start_operational()
    assert write_program(boot_rig, 1) == 0x08000022
    boot_rig.nmt(0x80)
    assert boot_rig.upload(0x1000)  # barrier: the NMT command was handled
    start_application(boot_rig)
    boot_rig.start_operational()
    assert write_program(boot_rig, 0) == 0x08000022  # stop while OPERATIONAL
    assert write_program(boot_rig, 1) == 0x08000022
    assert program_status(boot_rig) == ProgramStatus.STARTED


@pytest.mark.parametrize("value", [4, 7, 0xFF])
def test_unsupported_values_are_refused(boot_rig: Rig, value: int) -> None:
    assert write_program(boot_rig, value) == 0x06090030
    assert program_status(boot_rig) == ProgramStatus.STOPPED


def test_stop_clear_and_reset(boot_rig: Rig) -> None:
    start_application(boot_rig)
    assert write_program(boot_rig, 3) == 0x08000022  # clear only when stopped
    boots = boot_rig.log.data(HB).count(b"\x00")
    assert write_program(boot_rig, 2) is None  # reset: restart the application
    boot_rig.tick(START_DELAY)
    boot_rig.log.wait_for(lambda f: sum(bytes(m.data) == b"\x00" for m in f
                                        if m.arbitration_id == HB) == boots + 1)
    assert write_program(boot_rig, 0) is None  # stop: back to the bootloader, no boot-up
    assert program_status(boot_rig) == ProgramStatus.STOPPED
    assert write_program(boot_rig, 2) == 0x08000022  # no running program to reset
    boot_rig.log.clear()
    boot_rig.tick(2.0)
    assert program_status(boot_rig) == ProgramStatus.STOPPED
    assert boot_rig.log.data(HB) == []  # no heartbeat while stopped
    assert write_program(boot_rig, 3) is None
    assert program_status(boot_rig) == ProgramStatus.NO_PROGRAM
    flash = struct.unpack("<L", boot_rig.upload(0x1F57, 1))[0]
    assert flash_error(flash) == FlashError.NO_VALID_PROGRAM and flash == 0x02
    assert write_program(boot_rig, 1) == 0x08000022  # nothing to start
    assert write_program(boot_rig, 0) is None  # stopping a cleared program: nothing to do
    assert program_status(boot_rig) == ProgramStatus.NO_PROGRAM


def test_application_objects_refuse_writes_in_bootloader_mode(boot_rig: Rig) -> None:
    assert boot_rig.download(0x2000, 0, b"\x02") == 0x08000022  # command: nothing runs it
    assert boot_rig.upload(0x2000) == b"\x00"
    assert boot_rig.download(0x1017, 0, struct.pack("<H", 100)) is None  # communication ok
    start_application(boot_rig)
    assert boot_rig.download(0x2300, 1, boot_rig.upload(0x2300, 1)) is None


def test_identification_and_flash_status(boot_rig: Rig) -> None:
    ident = struct.unpack("<L", boot_rig.upload(0x1F56, 1))[0]
    expected = zlib.crc32(EDS.read_bytes(), zlib.crc32(f"sva-twin {sva.__version__}\n".encode()))
    assert ident == expected == software_identification(EDS)
    assert struct.unpack("<L", boot_rig.upload(0x1F57, 1))[0] == flash_status(FlashError.OK)
    assert boot_rig.download(0x1F56, 1, struct.pack("<L", 1)) == 0x06010002  # read only
    boot_rig.nmt(0x82)  # reset communication reloads 0x1000-0x1FFF: still the same values
    boot_rig.log.wait_count(HB, 2)
    assert struct.unpack("<L", boot_rig.upload(0x1F56, 1))[0] == ident


def test_nmt_reset_node_keeps_the_program_state(boot_rig: Rig) -> None:
    boot_rig.nmt(0x81)  # in the bootloader: it restarts the bootloader
    boot_rig.log.wait_count(HB, 2)
    assert program_status(boot_rig) == ProgramStatus.STOPPED
    start_application(boot_rig)
    boot_rig.nmt(0x81)  # a running application restarts, it does not fall back
    boot_rig.log.wait_for(lambda f: sum(m.arbitration_id == HB for m in f) >= 4)
    assert program_status(boot_rig) == ProgramStatus.STARTED


def test_autostart_is_the_default(rig: Rig) -> None:
    assert rig.device.program.started
    assert program_status(rig) == ProgramStatus.STARTED
    rig.tick(1.0)
    assert rig.log.wait_count(HB, 2) == [b"\x00", b"\x7f"]


def test_program_control_is_not_saved(bus_factory: Callable[[], can.BusABC], tmp_path) -> None:
    params = tmp_path / "params.json"
    for rig in make_rig(bus_factory, autostart=False, parameter_file=params):
        assert write_program(rig, 1) is None
        rig.tick(START_DELAY)
        assert rig.download(0x1010, 1, b"save") is None
    assert "1F51" not in params.read_text()


@pytest.mark.parametrize(("argv", "configured", "expected"), [
    ([], True, True),  # plain svanode: today's behaviour
    ([], False, False),  # the configuration file says autostart: false
    (["--siis"], True, False),
    (["--no-autostart"], True, False),
    (["--autostart"], False, True),  # the command line wins over the file
])
def test_svanode_autostart_switch(argv: list[str], configured: bool, expected: bool) -> None:
    import dataclasses

    from sva.cli import svanode
    from sva.config.schema import ActuatorConfig

    args = svanode.build_parser().parse_args(argv)
    config = dataclasses.replace(ActuatorConfig(), autostart=configured)
    assert svanode._autostart(args, config) is expected


def test_svanode_autostart_options_exclude_each_other() -> None:
    from sva.cli import svanode

    with pytest.raises(SystemExit):
        svanode.build_parser().parse_args(["--autostart", "--siis"])


def test_autostart_config_key(tmp_path) -> None:
    from sva.sim.scenario import ConfigError, load_config

    path = tmp_path / "actuator.yaml"
    path.write_text("autostart: false\n")
    assert load_config(path).autostart is False
    path.write_text("autostart: 3\n")
    with pytest.raises(ConfigError, match="autostart"):
        load_config(path)


def test_bootloader_holds_the_valve_and_stop_halts_a_stroke_where_it_is(
        bus_factory: Callable[[], can.BusABC]) -> None:
    """On a simulated world and a fake clock: in bootloader mode the valve and the spring stay
    as they are; started, a stroke runs; a stop mid-stroke leaves the valve where it is."""
    from canutil import FakeClock
    from sva.node.app import ActuatorNode
    from sva.node.objects import Origin
    from sva.profile import Command, Sva
    from sva.world import World

    clock = FakeClock()
    world = World()
    node = ActuatorNode(bus_factory(), NODE_ID, EDS, io=world, clock=clock, autostart=False)
    node.device.start()
    store = node.device._store  # the SDO server's path into the objects, without a master

    def run(periods: int) -> None:
        for _ in range(periods):
            assert node.step(clock.advance(node.firmware.dt))

    try:
        spring = world.read().p_spring
        run(300)  # 3 s in bootloader mode
        assert abs(world.truth().position) < 0.5
        assert world.read().p_spring == pytest.approx(spring, rel=0.02)  # not released
        assert node.firmware.state == State.S4_CLOSED and node.stats.steps == 300
        store.download(*PROGRAM, b"\x01", Origin.SDO)
        run(int(START_DELAY / node.firmware.dt) + 1)
        assert node.device.program.started
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
        while world.truth().position < 20.0:
            run(10)
        store.download(*PROGRAM, b"\x00", Origin.SDO)  # stop, mid-stroke
        at_stop = world.truth().position
        run(300)
        assert world.truth().position == pytest.approx(at_stop, abs=1.0)
        assert node.firmware.state == State.S10_OPENING  # frozen: the firmware is not stepped
        assert world.read().p_spring == pytest.approx(spring, rel=0.02)
    finally:
        node.stop()
