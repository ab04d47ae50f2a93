"""Bad input from the bus at the application level: every refusal has its abort code and
changes nothing; random frames on the node's COB-IDs never crash the running node."""

from __future__ import annotations

import math
import random
import struct

import pytest

from canutil import random_frame
from sva.profile import Command, FaultKind, Refusal, State

from .conftest import (
    COB_EMCY,
    COB_HEARTBEAT,
    COB_SDO_RX,
    HB_BOOTUP,
    NODE_ID,
    POSITION,
    TRANSPORTS,
    Hil,
    poll_until,
)

pytestmark = pytest.mark.parametrize("transport", TRANSPORTS, indirect=True)

STROKE = 20.0  # simulated seconds
ABORT_DEVICE_STATE = 0x08000022
ABORT_LOCAL_CONTROL = 0x08000021


def _f32(value: float) -> bytes:
    return struct.pack("<f", value)


def _app_objects(hil: Hil) -> dict[str, object]:
    """The application objects a refused write must leave alone."""
    return {
        "command 0x2000": hil.read(0x2000),
        "target 0x2001": hil.read(0x2001),
        "state 0x2002": hil.read(0x2002),
        "refusal 0x2003": hil.read(0x2003),
        "last command 0x2004": hil.read(0x2004),
        "fault injection 0x2101": [hil.read(0x2101, sub) for sub in range(1, 6)],
        "settings 0x2300/0x2301": [hil.read(i, s) for i in (0x2300, 0x2301) for s in (1, 2, 3)],
    }


# (name, index, subindex, data, abort code)
SDO_TABLE = [
    ("target above the travel", 0x2001, 0, _f32(120.0), 0x06090031),
    ("target below the travel", 0x2001, 0, _f32(-5.0), 0x06090032),
    ("command code above 8", 0x2000, 0, bytes([9]), 0x06090031),
    ("state is read-only", 0x2002, 0, bytes([5]), 0x06010002),
    ("refusal is read-only", 0x2003, 0, bytes([0]), 0x06010002),
    ("reported position is read-only", 0x6103, 1, _f32(45.0), 0x06010002),
    ("raw sensor is read-only", 0x6103, 9, _f32(45.0), 0x06010002),
    ("unknown object", 0x3000, 0, bytes([1]), 0x06020000),
    ("unknown sub-index", 0x2101, 9, bytes([1]), 0x06090011),
    ("recovery time below 100 ms", 0x2301, 2, struct.pack("<L", 50), 0x06090032),
    ("stroke timeout above 600 s", 0x2300, 3, struct.pack("<H", 601), 0x06090031),
    ("sensor select 3", 0x2101, 2, bytes([3]), 0x06090031),
    ("command with 2 bytes", 0x2000, 0, bytes([1, 0]), 0x06070012),
    # issue 7: non-finite CiA 443 channel limits, restricted SYNC CAN-IDs, a segmented size
    # other than the object's, a save with nowhere to store it
    ("NaN channel lower limit", 0x6103, 5, _f32(math.nan), 0x06090030),
    ("+inf channel upper limit", 0x6103, 4, _f32(math.inf), 0x06090030),
    ("-inf channel value difference", 0x6105, 6, _f32(-math.inf), 0x06090030),
    ("SYNC on the NMT CAN-ID", 0x1005, 0, struct.pack("<L", 0x000), 0x06090030),
    ("SYNC on the LSS CAN-ID", 0x1005, 0, struct.pack("<L", 0x7E5), 0x06090030),
    ("SYNC on an SDO CAN-ID", 0x1005, 0, struct.pack("<L", 0x620), 0x06090030),
    ("target with 5 bytes (segmented)", 0x2001, 0, bytes(5), 0x06070012),
    ("save without a parameter file", 0x1010, 1, struct.pack("<L", 0x65766173), 0x08000020),
    # issue 9: program control (0x1F51) takes writes only in PRE-OPERATIONAL, values 0-3
    ("program start while OPERATIONAL", 0x1F51, 1, bytes([1]), ABORT_DEVICE_STATE),
    ("program stop while OPERATIONAL", 0x1F51, 1, bytes([0]), ABORT_DEVICE_STATE),
    ("program control value 7", 0x1F51, 1, bytes([7]), 0x06090030),
    ("software identification is read-only", 0x1F56, 1, struct.pack("<L", 1), 0x06010002),
    ("flash status is read-only", 0x1F57, 1, struct.pack("<L", 0), 0x06010002),
]


@pytest.mark.parametrize(
    ("index", "subindex", "data", "code"),
    [pytest.param(*row[1:], id=row[0]) for row in SDO_TABLE],
)
def test_sdo_write_refused_and_nothing_changes(
    hil: Hil, index: int, subindex: int, data: bytes, code: int
) -> None:
    hil.start_operational()
    before = _app_objects(hil)
    assert hil.download(index, subindex, data) == code
    assert _app_objects(hil) == before
    assert hil.read(0x2002) == State.S4_CLOSED
    assert hil.log.frames(COB_EMCY) == []


# (name, value written to 0x1F51 sub 1 in PRE-OPERATIONAL, application started, abort code)
PROGRAM_CONTROL_TABLE = [
    ("clear while started", 3, ABORT_DEVICE_STATE),
    ("value 4", 4, 0x06090030),
    ("value 7", 7, 0x06090030),
    ("value 255", 255, 0x06090030),
]


@pytest.mark.parametrize(("value", "code"),
                         [pytest.param(*row[1:], id=row[0]) for row in PROGRAM_CONTROL_TABLE])
def test_program_control_refused_and_nothing_changes(hil: Hil, value: int, code: int) -> None:
    before = _app_objects(hil)
    mark = hil.log.mark()
    assert hil.download(0x1F51, 1, bytes([value])) == code
    assert hil.read(0x1F51, 1) == 1  # still started
    assert hil.read(0x1F57, 1) == 0  # the program is still there
    assert _app_objects(hil) == before
    hil.wait_heartbeat(0x7F, since=mark)  # still running: heartbeat, and no boot-up
    assert bytes([HB_BOOTUP]) not in hil.log.data(COB_HEARTBEAT, since=mark)


def test_unknown_object_upload_refused(hil: Hil) -> None:
    assert hil.upload_abort(0x3000) == 0x06020000
    assert hil.upload_abort(0x2002, 1) == 0x06090011
    assert hil.read(0x2002) == State.S4_CLOSED  # and the server goes on


#: How the valve gets to the state the command is refused in.
POWER_ON, OPENED, CLOSED_AGAIN = "closed-at-power-on", "opened", "closed-after-stroke"
_REACHED = {POWER_ON: State.S4_CLOSED, OPENED: State.S5_OPEN, CLOSED_AGAIN: State.S4_CLOSED}
#: Each refusal is probed this often, 0.5 simulated seconds apart (the valve rests meanwhile).
PROBES = 10

# (how, command, target for GOTO, refusal reason)
REFUSALS = [
    pytest.param(OPENED, Command.OPEN, None, Refusal.ALREADY_THERE),
    pytest.param(OPENED, Command.GOTO, 90.0, Refusal.ALREADY_THERE),
    pytest.param(OPENED, Command.HOLD, None, Refusal.NOT_ALLOWED_IN_STATE),
    pytest.param(OPENED, Command.PRELOAD, None, Refusal.NOT_ALLOWED_IN_STATE),
    pytest.param(POWER_ON, Command.CLOSE, None, Refusal.ALREADY_THERE),
    pytest.param(POWER_ON, Command.GOTO, 0.0, Refusal.ALREADY_THERE),
    pytest.param(POWER_ON, Command.RESET, None, Refusal.NOT_ALLOWED_IN_STATE),
    pytest.param(POWER_ON, Command.POWER_ON, None, Refusal.NOT_ALLOWED_IN_STATE),
    pytest.param(CLOSED_AGAIN, Command.CLOSE, None, Refusal.ALREADY_THERE),
    pytest.param(CLOSED_AGAIN, Command.HOLD, None, Refusal.NOT_ALLOWED_IN_STATE),
]


def _reach(hil: Hil, how: str) -> None:
    hil.start_operational()
    strokes = {POWER_ON: [], OPENED: [Command.OPEN], CLOSED_AGAIN: [Command.OPEN, Command.CLOSE]}
    for cmd in strokes[how]:
        mark = hil.tpdo.mark()
        assert hil.command(cmd) is None
        end = State.S5_OPEN if cmd == Command.OPEN else State.S4_CLOSED
        hil.wait_state(end, STROKE, since=mark)


@pytest.mark.parametrize(
    ("how", "cmd", "target", "reason"),
    [
        pytest.param(*p.values, marks=p.marks, id=f"{p.values[1].name}-{p.values[0]}")
        for p in REFUSALS
    ],
)
def test_command_refused_by_state(
    hil: Hil, how: str, cmd: Command, target: float | None, reason: Refusal
) -> None:
    _reach(hil, how)
    state = _REACHED[how]
    if target is not None:
        assert hil.write(0x2001, 0, target) is None
    before = _app_objects(hil)
    before.pop("refusal 0x2003")
    assert before["state 0x2002"] == state
    mark = hil.tpdo.mark()

    reasons = []
    for _ in range(PROBES):
        assert hil.write(0x2000, 0, int(cmd)) == ABORT_DEVICE_STATE
        after = _app_objects(hil)
        reasons.append(Refusal(after.pop("refusal 0x2003")))
        assert after == before  # 0x2000, 0x2002, 0x2004 ... unchanged
        hil.wait_sim_time(0.5)
    assert reasons == [reason] * PROBES
    assert set(hil.tpdo.values((0x2002, 0), mark)) <= {int(state)}  # no stroke started
    assert hil.read(0x2002) == state


def test_fault_injection_needs_test_mode(hil_factory) -> None:
    hil = hil_factory(test_mode=False)
    hil.start_operational()
    assert hil.write(0x2101, 1, 1) == ABORT_LOCAL_CONTROL
    assert hil.read(0x2101, 1) == 0
    for sub, value in ((2, 1), (3, int(FaultKind.ZERO_VOLT)), (4, 0.0)):
        assert hil.write(0x2101, sub, value) is None  # staging the fault is harmless
    assert hil.write(0x2101, 5, 1) == ABORT_DEVICE_STATE  # ... acting on it is refused
    hil.wait_sim_time(1.0)
    assert hil.read(0x2100, 1) == 0  # position sensor flags
    assert abs(hil.read(0x6103, 9)) < 2.0  # the raw sensor still reads the closed valve
    assert abs(hil.tpdo.latest(POSITION)) < 2.0
    assert hil.log.frames(COB_EMCY) == []


def test_fault_injection_bad_requests(hil: Hil) -> None:
    assert hil.write(0x2101, 1, 1) is None
    assert hil.write(0x2101, 3, int(FaultKind.NONE)) is None
    assert hil.write(0x2101, 5, 1) == 0x06090030  # inject "no fault"
    assert hil.download(0x2101, 3, bytes([8])) == 0x06090031  # no fault kind 8
    assert hil.download(0x2101, 5, bytes([3])) == 0x06090031  # no action 3
    assert hil.read(0x2100, 1) == 0


# ---- random frames --------------------------------------------------------------------------
FRAMES = 3000
SEED = 443_2026


RANDOM_COBS = ([0x000, 0x080, 0x200 + NODE_ID, 0x300 + NODE_ID, 0x400 + NODE_ID, 0x500 + NODE_ID]
               + [COB_SDO_RX] * 5 + [0x100, 0x7E5, COB_HEARTBEAT])
RANDOM_SDO_COMMANDS = [0x00, 0x20, 0x21, 0x23, 0x2B, 0x2F, 0x40, 0x60, 0x80, 0xA0, 0xC0]


def test_random_frames_while_running(hil: Hil) -> None:
    rng = random.Random(SEED)
    indices = [*sorted({e.index for e in hil.node.device.dictionary.entries()}), 0x3000, 0x1F00]
    hil.start_operational()
    assert hil.command(Command.OPEN) is None  # the loop is busy with a stroke meanwhile
    bus = hil.network.bus
    assert bus is not None
    device = hil.node.device

    def handled() -> int:
        stats = device.stats
        return stats.frames_received + stats.frames_ignored

    start = handled()
    for n in range(1, FRAMES + 1):
        bus.send(random_frame(rng, NODE_ID, indices, cobs=RANDOM_COBS,
                              sdo_commands=RANDOM_SDO_COMMANDS))
        if n % 100 == 0:  # back-pressure, so that no receive queue overflows
            poll_until(lambda n=n: handled() - start >= n - 50, hil.timeout(), "frames handled")
    poll_until(lambda: handled() - start >= FRAMES, hil.timeout(), "all frames handled")
    assert device.stats.handler_errors == 0
    assert device.running and hil.loop_alive()

    # The storm may have stopped, reset or reconfigured it: reset the node, then it must
    # boot, answer SDO and run a stroke as new.
    mark = hil.log.mark()
    hil.nmt(0x81)
    hil.log.wait_data(COB_HEARTBEAT, lambda d: d == bytes([HB_BOOTUP]), hil.timeout(), mark)
    # Barrier: answers to the storm's SDO requests may still be on their way.
    barrier = hil.log.mark()
    hil.send(COB_SDO_RX, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))
    hil.log.wait_data(
        0x580 + NODE_ID, lambda d: d[:4] == bytes([0x43, 0x00, 0x10, 0x00]), hil.timeout(), barrier
    )
    assert hil.read(0x1000) == 0x000001BB
    # Reset node restarts the firmware, not the valve: the storm's OPEN stroke was cut short,
    # so the firmware comes back holding where the valve is (or closed/open at an end).
    state = State(hil.read(0x2002))
    position = float(hil.read(0x6103, 1))
    expected = State.S4_CLOSED if position < 1.5 else State.S5_OPEN if position > 88.5 \
        else State.S6_HOLDING
    assert state == expected, (state, position)
    assert hil.write(0x1017, 0, 100) is None
    hil.start_operational()
    mark = hil.tpdo.mark()
    command = Command.CLOSE if state == State.S5_OPEN else Command.OPEN
    assert hil.command(command) is None
    moving = State.S9_CLOSING if command == Command.CLOSE else State.S10_OPENING
    hil.wait_state(moving, since=mark)
    hil.wait_position(lambda v: abs(v - position) > 5.0, STROKE, since=mark, what="moves 5 deg")
    assert hil.node.device.stats.handler_errors == 0
